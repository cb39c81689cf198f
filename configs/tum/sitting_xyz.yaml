# TUM RGB-D rgbd_dataset_freiburg3_sitting_xyz (fr3 camera).
inherit_from: tum.yaml
data:
  sequence: tum/rgbd_dataset_freiburg3_sitting_xyz
  camera: fr3
