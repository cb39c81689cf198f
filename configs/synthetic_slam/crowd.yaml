# DG-SLAM on the synthetic preset configs/synthetic/crowd.yaml.
inherit_from: synthetic.yaml
data:
  synthetic_preset: configs/synthetic/crowd.yaml
output:
  dir: output/synthetic_crowd
