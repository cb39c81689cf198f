# Shared by the walking_* presets (a fragment, not a preset: names starting with "_" are not listed).
# Two people: one walks back and forth across the room (turning at the ends), one comes in,
# sits down on a chair facing the camera, stands up and walks on. Keys: dgslam/data/synthetic/config.py.
num_frames: 150
people:
  - waypoints: [[2.4, 2.1], [4.4, 2.0], [4.3, 3.0], [1.7, 2.9], [1.8, 2.2]]
    speed: 1.0
    start: 0.0
    look: 0
  - waypoints: [[4.4, 3.5], [3.2, 3.7], [2.2, 2.4], [1.2, 2.6]]
    speed: 0.9
    start: 0.0
    sit_at: 1
    sit_yaw: -90.0
    sit_duration: 1.0
    height: 1.68
    look: 1
