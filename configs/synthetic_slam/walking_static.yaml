# DG-SLAM on the synthetic preset configs/synthetic/walking_static.yaml.
inherit_from: synthetic.yaml
data:
  synthetic_preset: configs/synthetic/walking_static.yaml
output:
  dir: output/synthetic_walking_static
