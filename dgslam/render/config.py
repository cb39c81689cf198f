"""Config of the Gaussian rasterizer (section ``render``)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal


@dataclass
class RenderConfig:
    backend: Literal["auto", "torch", "cpu", "gsplat"] = "auto"  # auto: gsplat on CUDA, cpu kernel on CPU
    near: float = 0.01  # metres; Gaussians closer than this to the camera are culled
    sh_degree: int = 3  # spherical-harmonics degree used for colour (0..3)
    background: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # RGB in [0,1] behind the map
