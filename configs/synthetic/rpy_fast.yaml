# The control for fast real hand-held motion: nothing moves but the camera, which stays almost in place
# and rolls, pitches and yaws quickly over a cluttered desk with a monitor about 1 m away (like TUM
# fr1/rpy: about 0.06-0.1 m/s and 50-80 deg/s, oscillating, so the speed varies a lot). The room is an
# office: plain walls, desks and floor (texture_contrast), papers, books and boxes on the desks. Empty masks.
num_frames: 200
camera:
  center: [1.55, 2.75, 1.35]
  look_at: [1.6, 4.3, 0.7]
  follow_look_at: false
  trans_amplitude: [0.05, 0.04, 0.04]
  trans_speed: 0.06
  rot_amplitude: [18.0, 14.0, 25.0]
  rot_speed: 60.0
  speed_variation: 0.9
room:
  texture_contrast: 0.1
  clutter: 60
