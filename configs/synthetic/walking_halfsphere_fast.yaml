# Two walking people; the camera sweeps a wide arc at real hand-held speed while looking at the room
# centre (the rates of TUM fr3/walking_halfsphere footage: about 0.25-0.3 m/s, 20-25 deg/s with the look-at turn).
inherit_from: _two_people.yaml
camera:
  center: [3.0, 0.75, 1.4]
  look_at: [3.0, 3.2, 1.0]
  follow_look_at: true
  trans_amplitude: [1.0, 0.3, 0.35]
  trans_speed: 0.3
  rot_amplitude: [12.0, 9.0, 5.0]
  rot_speed: 20.0
