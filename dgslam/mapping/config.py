"""Config of mapping: map optimisation, adaptive adding and pruning (section ``mapping``), paper section 3.4."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass
class MappingConfig:
    iters: int = 40  # optimisation iterations per keyframe (paper: 40)
    w_color: float = 0.9  # lambda_1 of paper eq. 11
    w_ssim: float = 0.2  # lambda_2 of paper eq. 11
    w_depth: float = 0.1  # lambda_3 of paper eq. 11
    prune_opacity: float = 0.005  # tau_alpha of paper eq. 12
    prune_max_scale: float = 0.4  # tau_s1 of paper eq. 12, metres
    prune_axis_ratio: float = 36.0  # tau_s2 of paper eq. 12
