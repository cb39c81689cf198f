# DG-SLAM on the synthetic preset configs/synthetic/moving_box.yaml.
inherit_from: synthetic.yaml
data:
  synthetic_preset: configs/synthetic/moving_box.yaml
output:
  dir: output/synthetic_moving_box
