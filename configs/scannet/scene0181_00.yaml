# ScanNet scene0181_00.
inherit_from: scannet.yaml
data:
  sequence: scannet/scene0181_00
