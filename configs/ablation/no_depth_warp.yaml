# Ablation: no depth-warp mask (the semantic prior alone marks dynamic pixels). Apply with --ablation.
masks:
  use_depth_warp: false
