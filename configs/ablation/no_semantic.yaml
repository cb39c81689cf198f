# Ablation: no semantic prior (the depth-warp mask alone marks dynamic pixels). Apply with --ablation.
masks:
  use_semantic: false
