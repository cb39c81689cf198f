# A real run on one GPU: droid.pth's architecture from scratch at 320x240, DROID's clip length, bf16 autocast.
#   python scripts/train_update.py configs/train/gpu.yaml --out output/train_gpu device=cuda
seed: 0
device: cuda
threads: 4
workers: 4
checkpoint_every: 500
val_every: 1000
val_clips: 16
data:
  presets: [walking_xyz, crowd, balloon, moving_box, walking_rpy, walking_halfsphere, static]
  seeds: [0, 1, 2, 3, 4, 5, 6, 7]
  val_seeds: [100, 101]
  frames: 300
  size: [320, 240]
  clip_len: 7
  max_gap: 60  # flow walk (data.flow_min/flow_max): DROID's 8-96 px at 512 wide, scaled to 320 and capped by what 300 frames reach
  flow_min: 5.0
  flow_max: 48.0
unroll:
  iters: 12
  ba_iters: 2
  edge_radius: 3
loss:
  match: 1.0  # the correlation volume trained at the true cell (dgslam/train/losses.py): without it no correspondence was learnt
optim:
  steps: 50000
  lr: 2.5e-4
  schedule: onecycle
  amp: true
