"""One call for a run's trajectory evaluation: ATE + RPE as configured, JSON, table and plots."""
from __future__ import annotations

from pathlib import Path
from typing import Optional

from dgslam.eval.ate import ate
from dgslam.eval.config import EvalConfig
from dgslam.eval.plots import plot_ate, plot_rpe
from dgslam.eval.rpe import rpe
from dgslam.eval.trajectory import Trajectory
from dgslam.utils.io import write_json_atomic


def evaluate_trajectory(
    gt: Trajectory, est: Trajectory, cfg: EvalConfig, out_dir: Optional[str | Path] = None
) -> dict:
    """ATE (``cfg.align``, ``cfg.max_dt``) and RPE (``cfg.rpe_delta`` frames or ``cfg.rpe_delta_s`` seconds).

    With ``out_dir``: writes ``trajectory_metrics.json`` and (``cfg.plots``) the PNGs beside it.

    Returns:
        ``{"ate": {...rmse, mean, median, std, min, max, n...}, "rpe": {...}, "table": str}``
    """
    a = ate(gt, est, align=cfg.align, max_dt=cfg.max_dt)
    if cfg.rpe_delta_s > 0:
        delta, unit = cfg.rpe_delta_s, "seconds"
    else:
        delta, unit = cfg.rpe_delta, "frames"
    r = rpe(gt, est, delta=delta, delta_unit=unit, all_pairs=cfg.rpe_all_pairs, align=cfg.align, max_dt=cfg.max_dt)
    out = {"ate": a.to_json(), "rpe": r.to_json(), "table": a.table() + "\n\n" + r.table()}
    if out_dir is not None:
        out_dir = Path(out_dir)
        write_json_atomic(out_dir / "trajectory_metrics.json", {"ate": out["ate"], "rpe": out["rpe"]})
        if cfg.plots:
            plot_ate(a, out_dir)
            plot_rpe(r, out_dir)
    return out
