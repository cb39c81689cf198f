"""The TUM trajectory format: ``timestamp tx ty tz qx qy qz qw`` per line, camera-to-world.

Used for ``groundtruth.txt`` of TUM / BONN and for the trajectory files of :mod:`dgslam.eval`.
Quaternions are xyzw (the order of :mod:`dgslam.geometry.se3`) and are normalised on reading.
"""
from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
import torch

from dgslam.data.errors import DatasetError
from dgslam.geometry import se3


def tq_to_poses(t: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Translations ``[N, 3]`` (metres) and quaternions ``[N, 4]`` xyzw -> poses ``[N, 4, 4]`` float64."""
    T = se3.pose_from_tq(torch.as_tensor(np.asarray(t, np.float64)), torch.as_tensor(np.asarray(q, np.float64)))
    return T.numpy()


def poses_to_tq(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Poses ``[N, 4, 4]`` -> (translations ``[N, 3]``, quaternions ``[N, 4]`` xyzw, ``qw >= 0``), float64."""
    t, q = se3.pose_to_tq(torch.as_tensor(np.asarray(poses, np.float64)))
    return t.numpy(), q.numpy()


def read_tum_poses(
    path: str | Path, nonfinite: Literal["error", "keep", "drop"] = "error"
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read a TUM trajectory file.

    Args:
        path: the file; ``#`` comments and blank lines are ignored, fields split on spaces or commas.
        nonfinite: a row with a non-finite value: raise, keep it (pose rows become NaN), or drop it.

    Returns:
        (timestamps ``[N]`` s, poses ``[N, 4, 4]`` float64 camera-to-world, line numbers ``[N]`` 1-based)

    Raises:
        DatasetError: missing file, a line without 8 numbers, a zero quaternion, or (``nonfinite="error"``)
        a non-finite value; the message names ``path:line``.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"missing trajectory file: {path}")
    rows, lines = [], []
    with open(path, "r", encoding="utf-8", errors="replace") as f:
        for lineno, raw in enumerate(f, 1):
            line = raw.strip()
            if not line or line.startswith("#"):
                continue
            parts = line.replace(",", " ").split()
            if len(parts) != 8:
                raise DatasetError(
                    f"{path}:{lineno}: expected 8 fields 'timestamp tx ty tz qx qy qz qw', got {len(parts)}: {line!r}"
                )
            try:
                vals = [float(p) for p in parts]
            except ValueError:
                bad = next(p for p in parts if not _is_float(p))
                raise DatasetError(f"{path}:{lineno}: {bad!r} is not a number") from None
            if not np.all(np.isfinite(vals)):
                if nonfinite == "error":
                    raise DatasetError(f"{path}:{lineno}: non-finite value in {line!r}")
                if nonfinite == "drop":
                    continue
            elif np.linalg.norm(vals[4:8]) < 1e-12:
                raise DatasetError(f"{path}:{lineno}: zero quaternion in {line!r}")
            rows.append(vals)
            lines.append(lineno)
    if not rows:
        return np.zeros(0), np.zeros((0, 4, 4)), np.zeros(0, dtype=np.int64)
    a = np.asarray(rows, dtype=np.float64)
    finite = np.all(np.isfinite(a), axis=1)
    poses = np.full((a.shape[0], 4, 4), np.nan)
    if finite.any():
        poses[finite] = tq_to_poses(a[finite, 1:4], a[finite, 4:8])
    return a[:, 0], poses, np.asarray(lines, dtype=np.int64)


def format_tum_lines(timestamps: np.ndarray, poses: np.ndarray) -> str:
    """Text of a TUM trajectory file for ``timestamps [N]`` (s) and camera-to-world ``poses [N, 4, 4]``."""
    timestamps = np.asarray(timestamps, np.float64)
    poses = np.asarray(poses, np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or timestamps.shape != (poses.shape[0],):
        raise ValueError(f"expected timestamps [N] and poses [N, 4, 4], got {timestamps.shape} and {poses.shape}")
    out = ["# timestamp tx ty tz qx qy qz qw (camera-to-world, metres)"]
    finite = np.all(np.isfinite(poses.reshape(len(poses), -1)), axis=1)
    t = np.full((len(poses), 3), np.nan)
    q = np.full((len(poses), 4), np.nan)
    if finite.any():
        t[finite], q[finite] = poses_to_tq(poses[finite])
    for ts, ti, qi in zip(timestamps, t, q):
        vals = " ".join(f"{v:.9f}" for v in np.concatenate([ti, qi]))
        out.append(f"{ts:.9f} {vals}")
    return "\n".join(out) + "\n"


def _is_float(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False
