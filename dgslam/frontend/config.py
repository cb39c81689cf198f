"""Config of the DROID-style coarse tracker (section ``frontend``), paper section 3.3."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional


@dataclass
class FrontendConfig:
    enabled: bool = True  # coarse tracking; false = constant-velocity initial poses
    weights: Optional[str] = None  # path to droid.pth; null = the weight-free classical flow
