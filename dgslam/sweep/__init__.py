"""Grids of runs: a sweep file (``spec.py``) becomes tasks, run one after the other or on Ray (``runner.py``);
``jobs.py`` builds the benchmark scripts' tasks (variants, synthetic and TUM sequences).

Only the runner is imported here: a Ray worker imports this package to run :func:`run_task`, and the runner needs
neither torch nor the SLAM code (a few MB per worker, where ``spec`` and ``jobs`` load the data and SLAM layers).
Import those from their modules (``from dgslam.sweep.spec import load_sweep``).
"""
from dgslam.sweep.runner import Task, finished_row, row_from_run, run_task, run_tasks

__all__ = ["Task", "finished_row", "row_from_run", "run_task", "run_tasks"]
