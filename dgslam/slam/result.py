"""What a run returns: per-keyframe records and the final trajectory (:class:`SLAMResult`)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np
import torch

from dgslam.mapping.mapper import Mapper, MappingStats
from dgslam.tracking.fine import TrackingResult

Tensor = torch.Tensor


@dataclass
class KeyframeInfo:
    """What happened at one keyframe: its coarse pose, fine tracking (None = not run) and mapping."""

    frame_index: int
    timestamp: float
    coarse_pose: Tensor
    tracking: Optional[TrackingResult]
    mapping: MappingStats
    dynamic_fraction: float


@dataclass
class SLAMResult:
    """The run's estimate.

    timestamps ``[N]`` s and poses ``[N, 4, 4]`` float64 camera-to-world of every frame (after the final BA and the
    trajectory filler); keyframe_indices (positions in that list) and keyframe_poses ``[K, 4, 4]``; the mapper (map
    and the keyframes it was optimised on, with their poses and masks); per-keyframe records; seconds per stage.
    """

    timestamps: np.ndarray
    poses: np.ndarray
    keyframe_indices: list[int]
    keyframe_poses: np.ndarray
    mapper: Mapper
    keyframes: list[KeyframeInfo]
    dynamic_masks: dict[int, Tensor]
    timing: dict[str, float] = field(default_factory=dict)
    frames_lost: list[int] = field(default_factory=list)  # frames with no pose (tracking lost; not in ``poses``)
    losses: list[list[int]] = field(default_factory=list)  # [first, last] frame of each loss
    loss_times: list[list[float]] = field(default_factory=list)  # [first, last] time stamp (s) of each loss
    relocalisations: int = 0
    frames_skipped: list[int] = field(default_factory=list)  # frames dropped because their time stamp went back
    pose_check_failures: int = 0  # tracked poses that failed the consistency check
