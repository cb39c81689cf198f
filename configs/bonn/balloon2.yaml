# BONN RGB-D Dynamic rgbd_bonn_balloon2.
inherit_from: bonn.yaml
data:
  sequence: bonn/rgbd_bonn_balloon2
