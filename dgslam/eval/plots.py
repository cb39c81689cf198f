"""PNG plots of trajectory errors (matplotlib, Agg backend; written atomically).

``plot_ate``: ``ate_trajectory.png`` (top x-y and side x-z views, ground truth as a grey line, the
aligned estimate coloured by its error) and ``ate_error.png`` (error over time, with RMSE / median).
``plot_rpe``: ``rpe_error.png`` (translation and rotation error over time).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from dgslam.utils.io import atomic_path


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=120, bbox_inches="tight")
    return path


def draw_trajectory(ax, result, axes_ij: tuple[int, int] = (0, 1), vmax: float | None = None, title: str = ""):
    """One 2-D view of an :class:`~dgslam.eval.ate.ATEResult` on ``ax``: ground truth as a grey line, the aligned
    estimate coloured by its error. ``axes_ij``: the world axes shown (0, 1) = x-y. Returns the scatter (colour bar)."""
    g, e, err = result.gt_positions, result.est_positions, result.errors
    a, b = axes_ij
    if vmax is None:
        vmax = float(err.max()) if err.size and err.max() > 0 else 1.0
    ax.plot(g[:, a], g[:, b], color="0.3", lw=1.5, zorder=3, label="ground truth")
    ax.plot(e[:, a], e[:, b], color="0.8", lw=0.8, zorder=1)
    sc = ax.scatter(e[:, a], e[:, b], c=err, cmap="viridis", vmin=0.0, vmax=vmax, s=8, zorder=2, label="estimate (aligned)")
    ax.set_xlabel(f"{'xyz'[a]} [m]")
    ax.set_ylabel(f"{'xyz'[b]} [m]")
    if title:
        ax.set_title(title)
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    return sc


def draw_ate_error(ax, result, t0: float | None = None, spans: list[tuple[float, float, str, str]] = ()):
    """ATE over time (seconds from ``t0``, default the first matched pose) with RMSE and median lines; ``spans``:
    ``(t_first, t_last, colour, label)`` shaded intervals in absolute seconds (e.g. where tracking was lost)."""
    t0 = float(result.timestamps[0]) if t0 is None and len(result.timestamps) else (t0 or 0.0)
    t = result.timestamps - t0
    ax.plot(t, result.errors, lw=1.0, label="error")
    ax.axhline(result.stats["rmse"], color="C3", ls="--", lw=1, label=f"rmse {result.stats['rmse']:.4f} m")
    ax.axhline(result.stats["median"], color="C2", ls=":", lw=1, label=f"median {result.stats['median']:.4f} m")
    labelled = set()
    for a, b, colour, label in spans:
        ax.axvspan(a - t0, b - t0, color=colour, alpha=0.25, lw=0, label=None if label in labelled else label)
        labelled.add(label)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("ATE [m]")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)


def plot_ate(result, out_dir: str | Path, prefix: str = "ate") -> list[Path]:
    """Write the trajectory and error-over-time figures of an :class:`~dgslam.eval.ate.ATEResult`."""
    plt = _pyplot()
    out_dir = Path(out_dir)
    paths = []

    fig, axes = plt.subplots(1, 2, figsize=(12, 5.5))
    for ax, ij, name in zip(axes, [(0, 1), (0, 2)], ["top view (x-y)", "side view (x-z)"]):
        sc = draw_trajectory(ax, result, ij, title=name)
    axes[0].legend(loc="best", fontsize=8)
    fig.colorbar(sc, ax=axes, shrink=0.85, label="ATE [m]")
    fig.suptitle(f"ATE rmse {result.stats['rmse']:.4f} m, align {result.align}, n={result.stats['n']}")
    paths.append(_save(fig, out_dir / f"{prefix}_trajectory.png"))
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(10, 4))
    draw_ate_error(ax, result)
    paths.append(_save(fig, out_dir / f"{prefix}_error.png"))
    plt.close(fig)
    return paths


def plot_rpe(result, out_dir: str | Path, prefix: str = "rpe") -> list[Path]:
    """Write translation / rotation error over time of an :class:`~dgslam.eval.rpe.RPEResult`."""
    plt = _pyplot()
    out_dir = Path(out_dir)
    t = result.timestamps - result.timestamps[0] if len(result.timestamps) else result.timestamps
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    a1.plot(t, result.trans_errors, lw=1.0)
    a1.axhline(result.trans_stats["rmse"], color="C3", ls="--", lw=1, label=f"rmse {result.trans_stats['rmse']:.4f} m")
    a1.set_ylabel("translation [m]")
    a1.legend(loc="best", fontsize=8)
    a2.plot(t, result.rot_errors, lw=1.0, color="C1")
    a2.axhline(result.rot_stats["rmse"], color="C3", ls="--", lw=1, label=f"rmse {result.rot_stats['rmse']:.4f} deg")
    a2.set_ylabel("rotation [deg]")
    a2.set_xlabel("time [s]")
    a2.legend(loc="best", fontsize=8)
    for a in (a1, a2):
        a.grid(alpha=0.3)
    fig.suptitle(f"RPE over {result.delta:g} {result.delta_unit}")
    path = _save(fig, out_dir / f"{prefix}_error.png")
    plt.close(fig)
    return [path]
