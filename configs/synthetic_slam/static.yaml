# DG-SLAM on the synthetic preset configs/synthetic/static.yaml.
inherit_from: synthetic.yaml
data:
  synthetic_preset: configs/synthetic/static.yaml
output:
  dir: output/synthetic_static
