# TUM RGB-D rgbd_dataset_freiburg2_desk_with_person (fr2 camera).
inherit_from: tum.yaml
data:
  sequence: tum/rgbd_dataset_freiburg2_desk_with_person
  camera: fr2
  undistort: true  # fr2 colour/depth carry the published k1, k2, p1, p2, k3 distortion
