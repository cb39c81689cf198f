"""Summary statistics of an error series, as the trajectory metrics report them."""
from __future__ import annotations

import numpy as np

STAT_KEYS = ("rmse", "mean", "median", "std", "min", "max", "n")


def error_stats(errors: np.ndarray) -> dict:
    """``errors [N]`` -> ``{rmse, mean, median, std (population), min, max, n}`` as plain floats / int."""
    e = np.asarray(errors, np.float64)
    if e.size == 0:
        return {k: (0 if k == "n" else float("nan")) for k in STAT_KEYS}
    return {
        "rmse": float(np.sqrt(np.mean(e * e))),
        "mean": float(np.mean(e)),
        "median": float(np.median(e)),
        "std": float(np.std(e)),
        "min": float(np.min(e)),
        "max": float(np.max(e)),
        "n": int(e.size),
    }


def format_table(title: str, rows: list[tuple[str, dict]], unit_note: str = "") -> str:
    """A fixed-width table: one column per statistic, one row per ``(label, stats)``."""
    head = f"{'':<18}" + "".join(f"{k:>12}" for k in STAT_KEYS)
    lines = [title + (f"  ({unit_note})" if unit_note else ""), head]
    for label, st in rows:
        cells = "".join(f"{st[k]:>12d}" if k == "n" else f"{st[k]:>12.6f}" for k in STAT_KEYS)
        lines.append(f"{label:<18}{cells}")
    return "\n".join(lines)
