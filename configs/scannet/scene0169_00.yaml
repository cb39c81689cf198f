# ScanNet scene0169_00.
inherit_from: scannet.yaml
data:
  sequence: scannet/scene0169_00
