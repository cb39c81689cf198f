"""Relative pose error (RPE), as in the TUM RGB-D benchmark: drift over a frame or time delta.

For a pose pair (i, j) of the associated trajectories, ``E = inv(inv(Q_i) Q_j) inv(P_i) P_j`` (Q ground
truth, P estimate); the translation error is ``|trans(E)|`` (metres) and the rotation error the angle
of ``rot(E)`` (degrees). Pairs: every i with its partner ``delta`` frames (or the frame nearest
``delta`` seconds) later (``all_pairs``, the benchmark's ``evaluate_rpe.py``), or a chain of
non-overlapping consecutive pairs (evo's default).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from dgslam.eval.align import Align, alignment, apply_alignment
from dgslam.eval.ate import match_trajectories
from dgslam.eval.stats import error_stats, format_table
from dgslam.eval.trajectory import Trajectory


def rotation_angle_deg(R: np.ndarray) -> np.ndarray:
    """Angle of rotations ``[..., 3, 3]`` in degrees, accurate near 0 and pi (atan2 of sin and cos)."""
    cos = (np.trace(R, axis1=-2, axis2=-1) - 1) / 2
    v = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    sin = np.linalg.norm(v, axis=-1) / 2
    return np.degrees(np.arctan2(sin, cos))


def pair_indices(
    timestamps: np.ndarray, delta: float, unit: Literal["frames", "seconds"], all_pairs: bool, tol: float
) -> np.ndarray:
    """``[K, 2]`` index pairs (i, j), j > i, ``delta`` frames apart or ``delta`` seconds (within ``tol`` s) apart."""
    n = len(timestamps)
    if unit == "frames":
        d = int(delta)
        if d < 1 or d != delta:
            raise ValueError(f"RPE frame delta must be a positive integer, got {delta}")
        if all_pairs:
            i = np.arange(max(n - d, 0))
            return np.stack([i, i + d], 1)
        ids = np.arange(0, n, d)
        return np.stack([ids[:-1], ids[1:]], 1)
    if unit != "seconds":
        raise ValueError(f"RPE delta unit must be frames or seconds, got {unit!r}")
    if delta <= 0:
        raise ValueError(f"RPE time delta must be > 0 seconds, got {delta}")
    t = np.asarray(timestamps, np.float64)

    def partner(i: int) -> int:
        target = t[i] + delta
        k = int(np.searchsorted(t, target))
        cands = [c for c in (k - 1, k) if i < c < n]
        if not cands:
            return -1
        c = min(cands, key=lambda c: abs(t[c] - target))
        return c if abs(t[c] - target) <= tol else -1

    if all_pairs:
        pairs = [(i, j) for i in range(n) if (j := partner(i)) >= 0]
    else:
        pairs, i = [], 0
        while i < n and (j := partner(i)) >= 0:
            pairs.append((i, j))
            i = j
    return np.asarray(pairs, dtype=np.int64).reshape(-1, 2)


@dataclass
class RPEResult:
    """RPE statistics: translation (m) and rotation (deg) per pair."""

    trans_stats: dict
    rot_stats: dict
    delta: float
    delta_unit: str
    all_pairs: bool
    align: str
    scale: float
    timestamps: np.ndarray  # [K] seconds of each pair's second pose
    trans_errors: np.ndarray  # [K] metres
    rot_errors: np.ndarray  # [K] degrees
    counts: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        return {
            "metric": "rpe", "delta": self.delta, "delta_unit": self.delta_unit, "all_pairs": self.all_pairs,
            "align": self.align, "scale": self.scale,
            "translation": {"unit": "m", **self.trans_stats}, "rotation": {"unit": "deg", **self.rot_stats},
            **self.counts,
        }  # fmt: skip

    def table(self) -> str:
        note = (
            f"translation m, rotation deg; delta={self.delta:g} {self.delta_unit}, "
            f"{'all' if self.all_pairs else 'consecutive'} pairs, align={self.align}"
        )
        return format_table("RPE (relative pose error)", [("translation [m]", self.trans_stats), ("rotation [deg]", self.rot_stats)], note)


def rpe(
    gt: Trajectory,
    est: Trajectory,
    delta: float = 1,
    delta_unit: Literal["frames", "seconds"] = "frames",
    all_pairs: bool = True,
    align: Align = "none",
    max_dt: float = 0.02,
) -> RPEResult:
    """Relative pose error of ``est`` against ``gt`` over ``delta`` frames or seconds.

    ``align`` matters only for ``sim3`` (the scale); RPE is invariant to a rigid alignment.
    Frame deltas count poses of the associated trajectories.
    """
    m = match_trajectories(gt, est, max_dt)
    R, t, s = alignment(m.est.positions, m.gt.positions, align)
    P = apply_alignment(m.est.poses, R, t, s)
    Q = m.gt.poses
    pairs = pair_indices(m.est.timestamps, delta, delta_unit, all_pairs, tol=max_dt)
    if len(pairs) == 0:
        raise ValueError(f"no pose pairs {delta} {delta_unit} apart among {len(P)} matched poses")
    i, j = pairs[:, 0], pairs[:, 1]
    Qrel = np.linalg.inv(Q[i]) @ Q[j]
    Prel = np.linalg.inv(P[i]) @ P[j]
    E = np.linalg.inv(Qrel) @ Prel
    te = np.linalg.norm(E[:, :3, 3], axis=1)
    re = rotation_angle_deg(E[:, :3, :3])
    counts = dict(n_gt=m.n_gt, n_est=m.n_est, n_matched=len(P), n_gt_nonfinite=m.n_gt_nonfinite, n_est_nonfinite=m.n_est_nonfinite)
    return RPEResult(error_stats(te), error_stats(re), float(delta), delta_unit, all_pairs, align, s,
                     m.est.timestamps[j], te, re, counts)  # fmt: skip


def consecutive_rpe_medians(gt: Trajectory, est: Trajectory, max_dt: float = 0.02) -> dict:
    """Per-frame drift: the median RPE over every pair of consecutive matched poses (delta 1 frame, no alignment).

    Returns ``{rpe_rot_deg_median: degrees, rpe_trans_m_median: metres}``.

    Raises:
        ValueError: fewer than two poses of ``est`` match ``gt`` within ``max_dt`` s.
    """
    r = rpe(gt, est, delta=1, delta_unit="frames", all_pairs=True, align="none", max_dt=max_dt)
    return {"rpe_rot_deg_median": r.rot_stats["median"], "rpe_trans_m_median": r.trans_stats["median"]}
