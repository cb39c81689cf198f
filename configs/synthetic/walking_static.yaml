# Two walking people; the camera is nearly still (like TUM fr3/walking_static: about 0.01 m/s, 1.4 deg/s).
inherit_from: _two_people.yaml
camera:
  center: [3.0, 0.7, 1.35]
  look_at: [3.0, 3.6, 1.0]
  follow_look_at: false
  trans_amplitude: [0.03, 0.03, 0.02]
  trans_speed: 0.012
  rot_amplitude: [1.5, 1.0, 0.3]
  rot_speed: 1.4
