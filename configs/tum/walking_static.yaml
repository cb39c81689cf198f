# TUM RGB-D rgbd_dataset_freiburg3_walking_static (fr3 camera).
inherit_from: tum.yaml
data:
  sequence: tum/rgbd_dataset_freiburg3_walking_static
  camera: fr3
