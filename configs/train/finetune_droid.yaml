# Fine-tune the public droid.pth (static TartanAir) on dynamic scenes, so that its confidence head learns to give
# moving pixels no weight (loss.weight up). The file is never downloaded: put it where model.init_from points
# (environment.md), or pass model.init_from=/path/to/droid.pth.
#   python scripts/train_update.py configs/train/finetune_droid.yaml --out output/finetune_droid
inherit_from: gpu.yaml
model:
  init_from: third_party/weights/droid.pth
loss:
  weight: 2.0
optim:
  steps: 5000
  lr: 5.0e-5
  warmup: 0.02
