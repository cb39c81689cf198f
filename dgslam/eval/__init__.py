"""Evaluation: trajectory I/O (TUM format), ATE, RPE, plots. Reconstruction / rendering metrics live beside them.

Public API::

    from dgslam.eval import read_trajectory, write_trajectory, Trajectory, ate, rpe
    r = ate(read_trajectory(gt_path), read_trajectory(est_path), align="se3")
    r.stats  # {"rmse", "mean", "median", "std", "min", "max" (metres), "n"}
"""
from dgslam.eval.align import horn, umeyama
from dgslam.eval.ate import ATEResult, ate, match_trajectories
from dgslam.eval.evaluate import evaluate_trajectory
from dgslam.eval.rpe import RPEResult, rpe
from dgslam.eval.stats import error_stats
from dgslam.eval.trajectory import Trajectory, TrajectoryError, read_trajectory, write_trajectory

__all__ = [
    "horn", "umeyama", "ATEResult", "ate", "match_trajectories", "evaluate_trajectory", "RPEResult", "rpe",
    "error_stats", "Trajectory", "TrajectoryError", "read_trajectory", "write_trajectory",
]  # fmt: skip
