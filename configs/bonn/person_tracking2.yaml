# BONN RGB-D Dynamic rgbd_bonn_person_tracking2.
inherit_from: bonn.yaml
data:
  sequence: bonn/rgbd_bonn_person_tracking2
