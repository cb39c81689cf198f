# Two walking people; the camera mostly rotates, rolling about its optical axis too
# (like TUM fr3/walking_rpy: about 0.09 m/s, 13 deg/s).
inherit_from: _two_people.yaml
camera:
  center: [3.0, 0.7, 1.35]
  look_at: [3.0, 3.6, 1.0]
  follow_look_at: false
  trans_amplitude: [0.15, 0.1, 0.1]
  trans_speed: 0.09
  rot_amplitude: [14.0, 10.0, 25.0]
  rot_speed: 14.0
