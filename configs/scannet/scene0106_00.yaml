# ScanNet scene0106_00.
inherit_from: scannet.yaml
data:
  sequence: scannet/scene0106_00
