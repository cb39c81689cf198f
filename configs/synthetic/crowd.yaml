# Four people (one passing close to the camera), a balloon and a pushed box: dynamic objects cover
# up to about half of the image at times. Only the people are in the semantic prior.
inherit_from: _two_people.yaml
camera:
  center: [3.0, 0.6, 1.35]
  look_at: [3.0, 3.6, 1.0]
  follow_look_at: false
  trans_amplitude: [0.3, 0.15, 0.15]
  trans_speed: 0.15
  rot_amplitude: [6.0, 4.0, 2.0]
  rot_speed: 6.0
people:
  - waypoints: [[2.4, 2.1], [4.4, 2.0], [4.3, 3.0], [1.7, 2.9], [1.8, 2.2]]
    speed: 1.0
    look: 0
  - waypoints: [[4.4, 3.5], [3.2, 3.7], [2.2, 2.4], [1.2, 2.6]]
    speed: 0.9
    sit_at: 1
    sit_yaw: -90.0
    sit_duration: 1.0
    height: 1.68
    look: 1
  - waypoints: [[4.6, 1.25], [1.4, 1.3]]
    speed: 0.8
    start: 0.3
    height: 1.8
    look: 2
  - waypoints: [[2.6, 4.3], [4.0, 2.0], [4.8, 2.9]]
    speed: 1.1
    start: 0.0
    height: 1.62
    look: 3
balloons:
  - center: [2.6, 2.2, 1.5]
    amplitude: [0.7, 0.5, 0.35]
    speed: 0.7
    radius: 0.22
boxes:
  - waypoints: [[2.2, 2.5], [4.6, 2.6], [3.0, 2.7]]
    size: [0.6, 0.45, 0.45]
    speed: 0.4
