# BONN RGB-D Dynamic (Palazzolo et al., IROS 2019): dataset-level settings; scene files inherit this.
# Layout under data.root: bonn/rgbd_bonn_<name>/{rgb.txt, depth.txt, groundtruth.txt, rgb/, depth/} (TUM layout).
# Intrinsics fx 542.822841, fy 542.576870, cx 315.593520, cy 237.756098; depth PNGs metres x 5000.
# Ground truth: groundtruth.txt is used as the file gives it (the tracked marker body in the mocap frame).
# The evaluation transform reproduced for BONN acts on the left (world frame), which aligned ATE/RPE
# ignore; see dgslam/data/tum.py. A marker-to-camera calibration, if you have one, goes in
# data.gt_transform_right (4x4, camera = marker @ R).
inherit_from: ../base.yaml
data:
  resize: auto  # working resolution: 320x240 on a CPU, native 640x480 on CUDA (dgslam/slam/resolution.py)
  dataset: bonn
  max_dt: 0.02
masks:
  semantic:
    provider: auto  # precomputed masks in <sequence>/semantic_mask/ if there, else the person segmenter if set up, else none (one warning; environment.md)
# The Gaussian map and fine tracking: at half the working resolution on a CPU (160x120), full resolution on CUDA.
# Explicit values (data.resize=[W, H], mapping.downscale=N) replace the automatic choice.
mapping:
  downscale: auto
tracking:
  downscale: auto
