# The test config (tests/test_train.py): a few minutes on a 2-core CPU. One small preset at 64x48, a small network.
#   python scripts/train_update.py configs/train/tiny.yaml --out output/train_tiny
seed: 0
threads: 2
workers: 0
checkpoint_every: 20
keep_checkpoints: 2
log_every: 5
val_every: 0
val_clips: 2
data:
  presets: [walking_xyz]
  seeds: [0]
  val_seeds: [100]
  frames: 20
  size: [64, 48]
  clip_len: 4
  max_gap: 2
model:
  base_dim: 8
  feature_dim: 32
  context_dim: 32
  corr_dim: 32
  flow_dim: 16
  corr_levels: 2
  corr_radius: 2
unroll:
  iters: 3
  ba_iters: 1
  edge_radius: 2
loss:
  match: 1.0  # the correlation volume trained at the true cell (dgslam/train/losses.py): without it no correspondence was learnt
optim:
  steps: 40
  lr: 1.0e-3
  schedule: onecycle
  warmup: 0.1
