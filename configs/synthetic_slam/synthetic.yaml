# DG-SLAM on the synthetic generator's sequences (generated into data.cache_dir on first use).
# Working resolution 320x240 (front end, motion masks); the Gaussian map and fine tracking render at 160x120
# (mapping.downscale / tracking.downscale = 2), for speed on a CPU (frames/s in BENCHMARKS.md).
inherit_from: ../base.yaml
data:
  dataset: synthetic
  resize: [320, 240]
masks:
  semantic:
    provider: synthetic
mapping:
  downscale: 2
tracking:
  downscale: 2
