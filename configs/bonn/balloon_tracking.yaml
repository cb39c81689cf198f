# BONN RGB-D Dynamic rgbd_bonn_balloon_tracking.
inherit_from: bonn.yaml
data:
  sequence: bonn/rgbd_bonn_balloon_tracking
