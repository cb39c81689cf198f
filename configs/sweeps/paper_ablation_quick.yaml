# The paper ablation (paper_ablation.yaml) cut to what a 2-core CPU runs in about half an hour: the balloon preset
# (an "undefined" dynamic object, the paper's reason to ablate on BONN) and the first real fr1/rpy segment, 40 frames
# each. BENCHMARKS.md "Sweeps and the paper ablation" was measured with it.
#   dgslam sweep configs/sweeps/paper_ablation_quick.yaml --out output/paper_ablation_quick
reference: full
frames: 40
set: [output.mesh=false]
resources: {cpus: 1, memory_gb: 4}
timeout_s: 3600
sequences:
  - {preset: balloon, seed: 0}
  - {tum: ../../../shared/data/tum_fr1_rpy_head100, camera: fr1}
variants:
  full: []
  no_depth_warp: [configs/ablation/no_depth_warp.yaml]
  no_semantic: [configs/ablation/no_semantic.yaml]
  no_masks: [configs/ablation/no_masks.yaml]
  no_coarse_tracking: [configs/ablation/no_coarse_tracking.yaml]
  no_fine_tracking: [configs/ablation/no_fine_tracking.yaml]
  no_adaptive_adding: [configs/ablation/no_adaptive_adding.yaml]
  no_pruning: [configs/ablation/no_pruning.yaml]
