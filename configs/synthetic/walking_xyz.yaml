# Two walking people; the camera sweeps along x, y and z with little rotation
# (like TUM fr3/walking_xyz: about 0.21 m/s, 5.5 deg/s). Keys: dgslam/data/synthetic/config.py.
inherit_from: _two_people.yaml
camera:
  center: [3.0, 0.7, 1.35]
  look_at: [3.0, 3.6, 1.0]
  follow_look_at: false
  trans_amplitude: [0.45, 0.25, 0.25]
  trans_speed: 0.21
  rot_amplitude: [5.0, 4.0, 0.0]
  rot_speed: 5.5
