# BONN RGB-D Dynamic rgbd_bonn_moving_nonobstructing_box2.
inherit_from: bonn.yaml
data:
  sequence: bonn/rgbd_bonn_moving_nonobstructing_box2
