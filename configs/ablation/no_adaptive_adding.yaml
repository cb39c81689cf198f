# Ablation: no adaptive adding: only the first frame initialises the map. Apply with --ablation.
mapping:
  add_enabled: false
