# Two balloons drifting erratically in front of the camera; no people, so the semantic prior is
# empty although much of the image moves (like BONN balloon, minus the person).
num_frames: 150
camera:
  center: [3.0, 0.7, 1.35]
  look_at: [3.0, 3.6, 1.0]
  follow_look_at: false
  trans_amplitude: [0.3, 0.2, 0.15]
  trans_speed: 0.15
  rot_amplitude: [5.0, 4.0, 2.0]
  rot_speed: 5.0
balloons:
  - center: [3.0, 1.8, 1.3]
    amplitude: [0.7, 0.4, 0.35]
    speed: 0.7
    radius: 0.26
  - center: [2.6, 2.8, 1.5]
    amplitude: [0.9, 0.4, 0.4]
    speed: 0.9
    radius: 0.18
