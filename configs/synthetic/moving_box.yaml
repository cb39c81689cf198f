# A box pushed across the floor and another carried at hip height; no people, empty prior
# (like BONN moving_nonobstructing_box / placing_box, minus the person).
num_frames: 150
camera:
  center: [3.0, 0.7, 1.35]
  look_at: [3.0, 3.6, 1.0]
  follow_look_at: false
  trans_amplitude: [0.3, 0.2, 0.15]
  trans_speed: 0.15
  rot_amplitude: [5.0, 4.0, 0.0]
  rot_speed: 5.0
boxes:
  - waypoints: [[1.5, 2.2], [4.5, 2.5]]
    size: [0.6, 0.45, 0.45]
    speed: 0.45
  - waypoints: [[4.6, 3.1], [1.8, 2.9]]
    size: [0.45, 0.35, 0.3]
    speed: 0.6
    lift: 0.75
