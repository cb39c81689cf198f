# Ablation: no pruning (neither eq. (13) nor the recheck of new Gaussians). Apply with --ablation.
mapping:
  prune_enabled: false
