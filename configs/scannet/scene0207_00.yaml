# ScanNet scene0207_00.
inherit_from: scannet.yaml
data:
  sequence: scannet/scene0207_00
