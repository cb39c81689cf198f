"""Config of the evaluation run after SLAM (section ``eval``)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass
class EvalConfig:
    align: Literal["se3", "sim3", "none"] = "se3"  # trajectory alignment for ATE (RGB-D: se3)
    rpe_delta: int = 1  # frames between the two poses of an RPE pair
