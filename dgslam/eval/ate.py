"""Absolute trajectory error (ATE), as in the TUM RGB-D benchmark (Sturm et al., IROS 2012).

The estimate is associated to the ground truth by timestamp (greedy nearest within ``max_dt``, each
pose used once, :func:`dgslam.data.association.associate`), aligned to it (Umeyama SE(3) by default,
Sim(3), or none) on camera positions, and the error of each matched pose is the distance between the
aligned estimated position and the ground-truth position, in metres.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dgslam.data.association import associate
from dgslam.eval.align import Align, alignment, apply_alignment
from dgslam.eval.stats import error_stats, format_table
from dgslam.eval.trajectory import Trajectory


@dataclass(frozen=True)
class Matched:
    """Two trajectories reduced to their associated, finite poses (same length, same order)."""

    gt: Trajectory
    est: Trajectory
    n_gt: int  # poses in the ground truth given
    n_est: int  # poses in the estimate given
    n_gt_nonfinite: int  # ground-truth rows skipped as non-finite
    n_est_nonfinite: int  # estimate rows skipped as non-finite


def match_trajectories(gt: Trajectory, est: Trajectory, max_dt: float) -> Matched:
    """Drop non-finite rows (counted), then associate by timestamp within ``max_dt`` seconds.

    Raises:
        ValueError: no pose pair within ``max_dt``.
    """
    gf, ef = gt.finite, est.finite
    g, e = gt.subset(gf), est.subset(ef)
    ie, ig = associate(e.timestamps, g.timestamps, max_dt)
    if len(ie) == 0:
        raise ValueError(
            f"no estimated pose within {max_dt} s of a ground-truth pose (estimate {len(e)} poses "
            f"{_span(e)}, ground truth {len(g)} poses {_span(g)})"
        )
    return Matched(g.subset(ig), e.subset(ie), len(gt), len(est), int((~gf).sum()), int((~ef).sum()))


def _span(t: Trajectory) -> str:
    return f"{t.timestamps.min():.3f}..{t.timestamps.max():.3f} s" if len(t) else "(empty)"


@dataclass
class ATEResult:
    """ATE statistics (metres) with what is needed to plot them."""

    stats: dict  # rmse, mean, median, std, min, max (m), n (matched poses)
    align: str
    rotation: np.ndarray  # [3, 3] of the alignment est -> gt
    translation: np.ndarray  # [3] metres
    scale: float
    max_dt: float
    timestamps: np.ndarray  # [n] seconds (estimate's)
    errors: np.ndarray  # [n] metres
    gt_positions: np.ndarray  # [n, 3]
    est_positions: np.ndarray  # [n, 3] aligned
    counts: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        out = dict(self.stats)
        out.update(
            metric="ate", unit="m", align=self.align, scale=self.scale, max_dt=self.max_dt,
            alignment_rotation=self.rotation.tolist(), alignment_translation=self.translation.tolist(), **self.counts,
        )  # fmt: skip
        return out

    def table(self) -> str:
        c = self.counts
        note = (
            f"metres; align={self.align}" + (f", scale={self.scale:.6f}" if self.align == "sim3" else "")
            + f"; matched {self.stats['n']} of {c.get('n_est', '?')} estimated / {c.get('n_gt', '?')} ground-truth poses"
        )  # fmt: skip
        skipped = [f"{c[k]} {k[2:].split('_')[0]} rows non-finite" for k in ("n_gt_nonfinite", "n_est_nonfinite") if c.get(k)]
        if skipped:
            note += "; skipped " + ", ".join(skipped)
        return format_table("ATE (absolute trajectory error, translation)", [("ate", self.stats)], note)


def ate(gt: Trajectory, est: Trajectory, align: Align = "se3", max_dt: float = 0.02) -> ATEResult:
    """Absolute trajectory error of ``est`` against ``gt``.

    Args:
        gt, est: camera-to-world trajectories; non-finite rows are skipped and counted.
        align: ``se3`` (Umeyama/Horn, RGB-D), ``sim3`` (with scale, monocular) or ``none``.
        max_dt: seconds; association tolerance.

    Example::

        r = ate(read_trajectory("groundtruth.txt"), read_trajectory("est.txt"))
        r.stats["rmse"]  # metres
    """
    m = match_trajectories(gt, est, max_dt)
    pg, pe = m.gt.positions, m.est.positions
    R, t, s = alignment(pe, pg, align)
    pe_al = apply_alignment(m.est.poses, R, t, s)[:, :3, 3]
    err = np.linalg.norm(pe_al - pg, axis=1)
    counts = dict(n_gt=m.n_gt, n_est=m.n_est, n_gt_nonfinite=m.n_gt_nonfinite, n_est_nonfinite=m.n_est_nonfinite)
    return ATEResult(error_stats(err), align, R, t, s, max_dt, m.est.timestamps, err, pg, pe_al, counts)
