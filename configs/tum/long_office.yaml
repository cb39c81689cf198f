# TUM RGB-D rgbd_dataset_freiburg3_long_office_household (fr3 camera).
inherit_from: tum.yaml
data:
  sequence: tum/rgbd_dataset_freiburg3_long_office_household
  camera: fr3
