# DG-SLAM on the synthetic preset configs/synthetic/rpy_fast.yaml (real hand-held speeds).
inherit_from: synthetic.yaml
data:
  synthetic_preset: configs/synthetic/rpy_fast.yaml
output:
  dir: output/synthetic_rpy_fast
