# TUM RGB-D rgbd_dataset_freiburg3_walking_halfsphere (fr3 camera).
inherit_from: tum.yaml
data:
  sequence: tum/rgbd_dataset_freiburg3_walking_halfsphere
  camera: fr3
