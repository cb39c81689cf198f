# Ablation: no fine (Gaussian) tracking: the front end's coarse poses only ("coarse_only"). Apply with --ablation.
tracking:
  enabled: false
