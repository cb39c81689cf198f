# DG-SLAM on the synthetic preset configs/synthetic/walking_halfsphere_fast.yaml (real hand-held speeds).
inherit_from: synthetic.yaml
data:
  synthetic_preset: configs/synthetic/walking_halfsphere_fast.yaml
output:
  dir: output/synthetic_walking_halfsphere_fast
