# Two people walking across the room, turning and one sitting down; the camera sweeps along x, y, z
# (like TUM fr3/walking_xyz: about 0.2 m/s and 5 deg/s). Keys: dgslam/data/synthetic/config.py.
num_frames: 150
camera:
  center: [3.0, 0.7, 1.35]
  look_at: [3.0, 3.6, 1.0]
  follow_look_at: true
  trans_amplitude: [0.45, 0.2, 0.2]
  trans_speed: 0.2
  rot_amplitude: [4.0, 3.0, 0.0]
  rot_speed: 2.0
people:
  - waypoints: [[0.8, 2.7], [5.0, 2.7], [5.0, 3.4]]
    speed: 1.0
    start: 0.0
    look: 0
  - waypoints: [[5.2, 3.3], [3.6, 3.2], [2.0, 3.0], [1.0, 2.2]]
    speed: 0.9
    start: 0.5
    sit_at: 2
    sit_yaw: -90.0
    sit_duration: 1.5
    height: 1.68
    look: 1
