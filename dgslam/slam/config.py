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
from dgslam.tracking.config import GeometryConfig, TrackingConfig
from dgslam.tracking.recovery import RecoveryConfig


@dataclass
class PipelineConfig:
    pipelined: bool = True  # map each keyframe in a worker thread while the front end goes on (dgslam/slam/worker.py); results identical to false (sequential)
    tracking_threads: int = 0  # torch/OpenMP threads of the tracking thread (front end, masks, fine tracking); 0 = automatic (half the usable cores, at least 1)
    mapping_threads: int = 0  # torch/OpenMP threads of the mapping tasks (worker, or loop thread when sequential); 0 = automatic (the cores tracking leaves, >= 1)
    refill_threads: int = 0  # threads of the final trajectory filler (frontend.refill, classical flow); any count gives the same result; 0 = tracking + mapping threads
    prefetch_frames: int = 2  # frames loaded (decoded, undistorted) ahead in a reader thread while the current one is tracked; 0 = load in the loop


@dataclass
class SLAMConfig:
    seed: int = 0  # seed of every random choice in the pipeline
    device: Literal["auto", "cpu", "cuda"] = "auto"  # torch device; auto = cuda when available
    data: DataConfig = field(default_factory=DataConfig)  # dataset loading (dgslam.data)
    masks: MasksConfig = field(default_factory=MasksConfig)  # motion masks (dgslam.masks), paper 3.2
    frontend: FrontendConfig = field(default_factory=FrontendConfig)  # DROID-style coarse tracking (dgslam.frontend), paper 3.3
    tracking: TrackingConfig = field(default_factory=TrackingConfig)  # fine Gaussian tracking (dgslam.tracking), paper 3.3
    geometry: GeometryConfig = field(default_factory=GeometryConfig)  # keyframes' point-to-plane alignment to the static scene's depth (dgslam.tracking.geometric)
    recovery: RecoveryConfig = field(default_factory=RecoveryConfig)  # tracking loss: unusable frames, pose checks, relocalisation (dgslam.tracking.recovery)
    mapping: MappingConfig = field(default_factory=MappingConfig)  # map optimisation, adding, pruning (dgslam.mapping), paper 3.4
    render: RenderConfig = field(default_factory=RenderConfig)  # the rasterizer (dgslam.render)
    eval: EvalConfig = field(default_factory=EvalConfig)  # evaluation after the run (dgslam.eval)
    output: OutputConfig = field(default_factory=OutputConfig)  # what a run writes (dgslam.slam)
    slam: PipelineConfig = field(default_factory=PipelineConfig)  # how the loop runs on the cores (dgslam.slam.worker, dgslam.utils.threads); changes speed only, never results


def load_slam_config(path: str | os.PathLike | None, overrides: Iterable[str] = ()) -> SLAMConfig:
    """Read a SLAM config file (with its ``inherit_from`` chain) and apply ``key.sub=value`` overrides."""
    return load_typed(SLAMConfig, path, overrides)
