"""Thread counts: the one place that decides how many torch/OpenMP threads each part of a run uses.

torch's intra-op thread count (and OpenMP's, which the CPU rasterizer follows) is a per-thread setting. A run has at
most two busy threads: the tracking thread (the caller: front end, motion masks, fine tracking) and, with
``slam.pipelined``, the mapping worker. :func:`thread_plan` gives each its count from ``slam.tracking_threads`` /
``slam.mapping_threads`` (0 = automatic):

* the tracking thread gets half the usable cores (at least 1), the mapping worker the rest (at least 1): 1 and 1
  on a 2-core machine, where each stage keeps one core busy (more threads per stage would oversubscribe the cores,
  and OpenMP teams that wait for a busy core run far slower than one thread);
* the same counts when sequential (``slam.pipelined: false``), where the mapping tasks run in the caller's thread
  with the mapping count: reductions split over a different number of threads round differently, and the two
  orders must give identical results.

The defaults were measured on the project's 2-core machine (BENCHMARKS.md "Speed"). ``OMP_WAIT_POLICY`` is set to
PASSIVE in ``dgslam/__init__.py`` for the same reason.
"""
from __future__ import annotations

import os
from typing import NamedTuple

import torch


class ThreadPlan(NamedTuple):
    """torch intra-op threads of the tracking thread and of the mapping tasks."""

    tracking: int
    mapping: int


def usable_cpus() -> int:
    """Cores this process may run on (its CPU affinity where the platform tells it)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def thread_plan(tracking_threads: int = 0, mapping_threads: int = 0, cpus: int | None = None) -> ThreadPlan:
    """The thread counts of a run (see the module docstring); explicit counts (> 0) are taken as given."""
    if tracking_threads < 0 or mapping_threads < 0:
        raise ValueError(f"slam.tracking_threads / slam.mapping_threads must be >= 0 (0 = automatic), got "
                         f"{tracking_threads} / {mapping_threads}")
    n = usable_cpus() if cpus is None else max(1, int(cpus))
    track = tracking_threads or max(1, n // 2)
    mapping = mapping_threads or max(1, n - track)
    return ThreadPlan(track, mapping)


def set_torch_threads(n: int) -> int:
    """Set the calling thread's torch (and OpenMP) intra-op thread count; returns the previous count."""
    old = torch.get_num_threads()
    if n > 0 and old != n:
        torch.set_num_threads(n)
    return old
