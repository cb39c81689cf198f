# ScanNet (Dai et al., CVPR 2017), scenes exported with ScanNet's SensReader; scene files inherit this.
# Layout under data.root: scannet/scene<id>/{color/<i>.jpg, depth/<i>.png (mm), pose/<i>.txt (camera-to-world),
# intrinsic/intrinsic_depth.txt}. Colour is resized to the depth resolution (640x480), depth intrinsics used.
# Non-finite poses are flagged invalid and excluded from evaluation (with a warning).
inherit_from: ../base.yaml
data:
  dataset: scannet
  crop_edge: 10  # the registered colour/depth have dark, invalid borders; 10 px as NICE-SLAM crops
  scannet_fps: 30.0
