# ScanNet scene0059_00.
inherit_from: scannet.yaml
data:
  sequence: scannet/scene0059_00
