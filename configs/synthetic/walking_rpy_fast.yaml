# Two walking people; the camera rolls, pitches and yaws at real hand-held speed while drifting
# (the rates the TUM fr3/walking_rpy footage shows: about 20-25 deg/s and 0.2 m/s).
inherit_from: _two_people.yaml
camera:
  center: [3.0, 0.7, 1.35]
  look_at: [3.0, 3.6, 1.0]
  follow_look_at: false
  trans_amplitude: [0.3, 0.15, 0.15]
  trans_speed: 0.2
  rot_amplitude: [14.0, 10.0, 25.0]
  rot_speed: 23.0
