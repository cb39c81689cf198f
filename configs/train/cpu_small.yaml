# A small update operator trained on this project's dynamic presets on a 2-core CPU (hours): 160x120 frames (a
# 20x15 grid), a network of about a tenth of droid.pth's parameters, four presets x four seeds, two held-out seeds.
# Clips are flow walks (data.flow_min/flow_max: DROID's 8-96 px at 512 wide, scaled to 160 and capped by what the
# 150-frame presets reach): consecutive frames of the presets move ~0.5 px, and gap-sampled clips taught no motion.
#   python scripts/train_update.py configs/train/cpu_small.yaml --out output/train_cpu_small
seed: 0
threads: 2
workers: 1
checkpoint_every: 100
val_every: 250
val_clips: 8
data:
  presets: [walking_xyz, crowd, balloon, moving_box]
  seeds: [0, 1, 2, 3]
  val_seeds: [100, 101]
  frames: 150
  size: [160, 120]
  clip_len: 5
  max_gap: 40
  flow_min: 3.0
  flow_max: 24.0
model:
  base_dim: 16
  feature_dim: 64
  context_dim: 64
  corr_dim: 64
  flow_dim: 32
  corr_levels: 3
  corr_radius: 3
unroll:
  iters: 6
  ba_iters: 2
  edge_radius: 2
loss:
  match: 1.0  # the correlation volume trained at the true cell (dgslam/train/losses.py): without it no correspondence was learnt
optim:
  steps: 3000
  lr: 5.0e-4
  schedule: onecycle
