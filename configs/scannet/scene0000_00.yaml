# ScanNet scene0000_00.
inherit_from: scannet.yaml
data:
  sequence: scannet/scene0000_00
