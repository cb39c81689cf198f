"""Config of fine (Gaussian-splatting) camera tracking (section ``tracking``), paper section 3.3."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass
class TrackingConfig:
    enabled: bool = True  # fine tracking against the map; false = coarse pose only
    iters: int = 20  # optimisation iterations per frame (paper: 20)
    opacity_threshold: float = 0.99  # tau_track: accumulated opacity above which a pixel is reliable
    w_color: float = 0.5  # lambda_1 of paper eq. 9 (colour term)
    w_depth: float = 1.0  # lambda_2 of paper eq. 9 (depth term)
