# TUM RGB-D benchmark (Sturm et al., IROS 2012): dataset-level settings; scene files inherit this.
# Layout under data.root: tum/rgbd_dataset_freiburg<k>_<name>/{rgb.txt, depth.txt, groundtruth.txt, rgb/, depth/}
# (the benchmark's .tgz archives unpacked as they are). Depth PNGs: metres x 5000.
inherit_from: ../base.yaml
data:
  resize: auto  # working resolution: 320x240 on a CPU, native 640x480 on CUDA (dgslam/slam/resolution.py)
  dataset: tum
  max_dt: 0.02  # colour/depth association as the benchmark's associate.py
  undistort: true  # fr1/fr2 frames are distorted (fr1 k1 0.26): undistorted before use (the default; fr3 has no distortion)
masks:
  semantic:
    provider: auto  # precomputed masks in <sequence>/semantic_mask/ if there, else the person segmenter if set up, else none (one warning; environment.md)
# The Gaussian map and fine tracking: at half the working resolution on a CPU (160x120), full resolution on CUDA.
# Explicit values (data.resize=[W, H], mapping.downscale=N) replace the automatic choice.
mapping:
  downscale: auto
tracking:
  downscale: auto
