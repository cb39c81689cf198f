# The paper's ablation study (section 4.4, Table 4: average ATE over seven BONN sequences) on what this project can
# run: the synthetic dynamic presets (people, a balloon, boxes: the BONN-like "undefined dynamic objects") and the real
# shared fr1/rpy segments (static, real sensor). Each variant is one component off; full is the reference.
#   dgslam sweep configs/sweeps/paper_ablation.yaml --out output/paper_ablation
reference: full
frames: 60
set: [output.mesh=false]
resources: {cpus: 1, memory_gb: 4}
timeout_s: 3600
sequences:
  - {preset: walking_xyz, seed: 0}
  - {preset: balloon, seed: 0}
  - {preset: crowd, seed: 0}
  - {preset: moving_box, seed: 0}
  - {tum: ../../../shared/data/tum_fr1_rpy_head100, camera: fr1}
  - {tum: ../../../shared/data/tum_fr1_rpy_400_599, camera: fr1}
variants:
  full: []
  no_depth_warp: [configs/ablation/no_depth_warp.yaml]
  no_semantic: [configs/ablation/no_semantic.yaml]
  no_masks: [configs/ablation/no_masks.yaml]
  no_coarse_tracking: [configs/ablation/no_coarse_tracking.yaml]
  no_fine_tracking: [configs/ablation/no_fine_tracking.yaml]
  no_adaptive_adding: [configs/ablation/no_adaptive_adding.yaml]
  no_pruning: [configs/ablation/no_pruning.yaml]
