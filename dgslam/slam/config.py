"""The whole run's config: one typed section per module (see ``configs/base.yaml``)."""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Iterable, Literal

from dgslam.config import load_typed
from dgslam.data.config import DataConfig
from dgslam.eval.config import EvalConfig
from dgslam.frontend.config import FrontendConfig
from dgslam.mapping.config import MappingConfig
from dgslam.masks.config import MasksConfig
from dgslam.render.config import RenderConfig
from dgslam.slam.output_config import OutputConfig
from dgslam.tracking.config import TrackingConfig


@dataclass
class SLAMConfig:
    seed: int = 0  # seed of every random choice in the pipeline
    device: Literal["auto", "cpu", "cuda"] = "auto"  # torch device; auto = cuda when available
    data: DataConfig = field(default_factory=DataConfig)  # dataset loading (dgslam.data)
    masks: MasksConfig = field(default_factory=MasksConfig)  # motion masks (dgslam.masks), paper 3.2
    frontend: FrontendConfig = field(default_factory=FrontendConfig)  # DROID-style coarse tracking (dgslam.frontend), paper 3.3
    tracking: TrackingConfig = field(default_factory=TrackingConfig)  # fine Gaussian tracking (dgslam.tracking), paper 3.3
    mapping: MappingConfig = field(default_factory=MappingConfig)  # map optimisation, adding, pruning (dgslam.mapping), paper 3.4
    render: RenderConfig = field(default_factory=RenderConfig)  # the rasterizer (dgslam.render)
    eval: EvalConfig = field(default_factory=EvalConfig)  # evaluation after the run (dgslam.eval)
    output: OutputConfig = field(default_factory=OutputConfig)  # what a run writes (dgslam.slam)


def load_slam_config(path: str | os.PathLike | None, overrides: Iterable[str] = ()) -> SLAMConfig:
    """Read a SLAM config file (with its ``inherit_from`` chain) and apply ``key.sub=value`` overrides."""
    return load_typed(SLAMConfig, path, overrides)
