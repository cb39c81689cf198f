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
  - waypoints: [[2.3, 2.5], [4.0, 2.6]]
    size: [0.8, 0.6, 0.6]
    speed: 0.45
  - waypoints: [[4.2, 2.2], [1.9, 2.1]]
    size: [0.5, 0.4, 0.35]
    speed: 0.6
    lift: 0.8
