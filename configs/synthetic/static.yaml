# The control: nothing moves but the camera (walking_xyz's motion), empty masks.
num_frames: 150
camera:
  center: [3.0, 0.7, 1.35]
  look_at: [3.0, 3.6, 1.0]
  follow_look_at: false
  trans_amplitude: [0.45, 0.25, 0.25]
  trans_speed: 0.21
  rot_amplitude: [5.0, 4.0, 0.0]
  rot_speed: 5.5
