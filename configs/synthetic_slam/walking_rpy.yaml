# DG-SLAM on the synthetic preset configs/synthetic/walking_rpy.yaml.
inherit_from: synthetic.yaml
data:
  synthetic_preset: configs/synthetic/walking_rpy.yaml
output:
  dir: output/synthetic_walking_rpy
