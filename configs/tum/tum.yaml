# TUM RGB-D benchmark (Sturm et al., IROS 2012): dataset-level settings; scene files inherit this.
# Layout under data.root: tum/rgbd_dataset_freiburg<k>_<name>/{rgb.txt, depth.txt, groundtruth.txt, rgb/, depth/}
# (the benchmark's .tgz archives unpacked as they are). Depth PNGs: metres x 5000.
inherit_from: ../base.yaml
data:
  dataset: tum
  max_dt: 0.02  # colour/depth association as the benchmark's associate.py
masks:
  semantic:
    provider: precomputed  # label maps in <sequence>/semantic_mask/ (see environment.md)
