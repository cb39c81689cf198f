# Two walking people; the camera sweeps a wide arc while looking at the room centre
# (like TUM fr3/walking_halfsphere: about 0.22 m/s, 18 deg/s including the look-at turn).
inherit_from: _two_people.yaml
camera:
  center: [3.0, 0.75, 1.4]
  look_at: [3.0, 3.2, 1.0]
  follow_look_at: true
  trans_amplitude: [1.0, 0.3, 0.35]
  trans_speed: 0.22
  rot_amplitude: [8.0, 6.0, 3.0]
  rot_speed: 8.0
