# ScanNet (Dai et al., CVPR 2017), scenes exported with ScanNet's SensReader; scene files inherit this.
# Layout under data.root: scannet/scene<id>/{color/<i>.jpg, depth/<i>.png (mm), pose/<i>.txt (camera-to-world),
# intrinsic/intrinsic_depth.txt}. Colour is resized to the depth resolution (640x480), depth intrinsics used.
# Non-finite poses are flagged invalid and excluded from evaluation (with a warning).
inherit_from: ../base.yaml
data:
  dataset: scannet
  crop_edge: 10  # the registered colour/depth have dark, invalid borders; 10 px as NICE-SLAM crops
  scannet_fps: 30.0
# Working resolution of DG-SLAM on a 2-core CPU (see BENCHMARKS.md "Whole SLAM"): Gaussian map and fine tracking at half
# the frame size (the loader's 640x480 minus the crop); add data.resize to shrink the front end's frames too.
mapping:
  downscale: 2
tracking:
  downscale: 2
