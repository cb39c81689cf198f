# DG-SLAM on the synthetic preset configs/synthetic/balloon.yaml.
inherit_from: synthetic.yaml
data:
  synthetic_preset: configs/synthetic/balloon.yaml
output:
  dir: output/synthetic_balloon
