"""Config of the evaluation run after SLAM (section ``eval``)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass
class EvalConfig:
    align: Literal["se3", "sim3", "none"] = "se3"  # trajectory alignment for ATE (RGB-D: se3; sim3 for monocular)
    max_dt: float = 0.02  # seconds; estimate/ground-truth timestamp association tolerance
    rpe_delta: int = 1  # frames between the two poses of an RPE pair (when rpe_delta_s is 0)
    rpe_delta_s: float = 0.0  # seconds between the two poses of an RPE pair; > 0 overrides rpe_delta
    rpe_all_pairs: bool = True  # RPE over every pose and its partner (TUM evaluate_rpe); false = non-overlapping chain (evo default)
    plots: bool = True  # write the trajectory / error PNGs beside the metrics JSON
