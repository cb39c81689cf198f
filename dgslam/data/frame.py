"""The records a loader produces.

``Frame`` is what the SLAM pipeline receives. It has no ground-truth field: ground truth
lives in :class:`GroundTruth`, which a loader hands out separately (``Sequence.ground_truth``)
for evaluation only. The pipeline's entry point takes frames, never a ``Sequence``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from dgslam.geometry.camera import Intrinsics


@dataclass(frozen=True)
class Frame:
    """One RGB-D frame.

    Attributes:
        index: position in the loaded sequence (0-based, after start/stride).
        timestamp: seconds (the colour image's timestamp).
        rgb: ``[H, W, 3]`` float32 in [0, 1].
        depth: ``[H, W]`` float32 metres, 0 = invalid.
        intrinsics: pinhole intrinsics for this frame's resolution.
        semantic: optional ``[H, W]`` bool, True = dynamic by the semantic prior.
        name: the colour file's stem, used to match precomputed masks.
        depth_timestamp: seconds, the depth image's own timestamp (TUM: associated within ``data.max_dt``); None =
            taken with the colour image.
    """

    index: int
    timestamp: float
    rgb: np.ndarray
    depth: np.ndarray
    intrinsics: Intrinsics
    semantic: Optional[np.ndarray] = None
    name: str = ""
    depth_timestamp: Optional[float] = None


@dataclass(frozen=True)
class GroundTruth:
    """Ground-truth camera-to-world poses for evaluation: ``timestamps [N]``, ``poses [N, 4, 4]`` (float64).

    ``valid [N]`` bool marks the rows with a usable pose (ScanNet's non-finite poses, frames with no
    ground truth near them); invalid rows hold NaN. None = all rows valid.
    """

    timestamps: np.ndarray
    poses: np.ndarray
    valid: Optional[np.ndarray] = None
