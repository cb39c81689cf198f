"""Trajectories in the TUM format: ``timestamp tx ty tz qx qy qz qw`` per line, camera-to-world.

Example::

    traj = read_trajectory("groundtruth.txt")     # Trajectory: timestamps [N] s, poses [N, 4, 4]
    write_trajectory("out/est.txt", traj)          # atomic (temp file + rename)
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from dgslam.data.errors import DatasetError
from dgslam.data.frame import GroundTruth
from dgslam.data.tum_format import format_tum_lines, read_tum_poses
from dgslam.utils.io import write_text_atomic


class TrajectoryError(DatasetError):
    """A trajectory file that cannot be read (names ``file:line``)."""


@dataclass(frozen=True)
class Trajectory:
    """``timestamps [N]`` seconds and camera-to-world ``poses [N, 4, 4]`` float64 (NaN rows = no pose)."""

    timestamps: np.ndarray
    poses: np.ndarray

    def __post_init__(self):
        t = np.asarray(self.timestamps, np.float64)
        P = np.asarray(self.poses, np.float64)
        if t.ndim != 1 or P.shape != (t.shape[0], 4, 4):
            raise ValueError(f"Trajectory needs timestamps [N] and poses [N, 4, 4], got {t.shape} and {P.shape}")
        object.__setattr__(self, "timestamps", t)
        object.__setattr__(self, "poses", P)

    def __len__(self) -> int:
        return len(self.timestamps)

    @property
    def positions(self) -> np.ndarray:
        """``[N, 3]`` camera centres in the world, metres."""
        return self.poses[:, :3, 3]

    @property
    def finite(self) -> np.ndarray:
        """``[N]`` bool: rows whose pose is finite."""
        return np.all(np.isfinite(self.poses.reshape(len(self), -1)), axis=1)

    def subset(self, mask_or_idx) -> "Trajectory":
        return Trajectory(self.timestamps[mask_or_idx], self.poses[mask_or_idx])

    def sorted(self) -> "Trajectory":
        return self.subset(np.argsort(self.timestamps, kind="stable"))

    @staticmethod
    def from_ground_truth(gt: GroundTruth) -> "Trajectory":
        """The valid rows of a loader's :class:`GroundTruth`."""
        t = Trajectory(gt.timestamps, gt.poses)
        keep = t.finite if gt.valid is None else (np.asarray(gt.valid, bool) & t.finite)
        return t.subset(keep)


def read_trajectory(path: str | Path, nonfinite: Literal["error", "keep", "drop"] = "error") -> Trajectory:
    """Read a TUM-format file (``#`` comments, blank lines ignored; quaternions normalised).

    Args:
        nonfinite: a row with a NaN/inf: raise (naming ``file:line``), keep it as a NaN pose, or drop it.

    Raises:
        TrajectoryError: missing file, a malformed line (``file:line``), or an empty file.
    """
    try:
        t, P, _ = read_tum_poses(path, nonfinite=nonfinite)
    except DatasetError as e:
        raise TrajectoryError(str(e)) from None
    if len(t) == 0:
        raise TrajectoryError(f"{path}: no poses in the file")
    return Trajectory(t, P)


def write_trajectory(path: str | Path, traj: Trajectory) -> Path:
    """Write ``traj`` in the TUM format, atomically. Returns the path."""
    write_text_atomic(path, format_tum_lines(traj.timestamps, traj.poses))
    return Path(path)
