# Ablation: no motion mask at all (the static-scene assumption of SplaTAM / MonoGS). Apply with --ablation.
masks:
  use_depth_warp: false
  use_semantic: false
