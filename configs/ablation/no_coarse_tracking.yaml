# Ablation: no coarse tracking: a constant-velocity start refined by fine tracking on every frame ("fine_only").
# Apply with --ablation.
frontend:
  enabled: false
