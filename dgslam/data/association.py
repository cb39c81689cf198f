"""Timestamp association, as the TUM RGB-D benchmark's ``associate.py`` does it.

Two lists of timestamps are matched greedily by smallest absolute difference: every candidate
pair closer than ``max_dt`` is considered, the closest pair is taken first, and each entry is used
at most once. The matches are returned sorted by the first list's time.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dgslam.data.errors import DatasetError


@dataclass(frozen=True)
class ListEntry:
    """One data line of a TUM list file (``rgb.txt``, ``depth.txt``, ``groundtruth.txt``)."""

    timestamp: float  # seconds
    fields: tuple[str, ...]  # the line's remaining fields
    line: int  # 1-based line number in the file


def read_list_file(path: Path, min_fields: int = 1) -> list[ListEntry]:
    """Read a TUM list file: ``timestamp field...`` per line, ``#`` comments and blank lines ignored.

    Raises:
        DatasetError: missing file, or a line with a bad timestamp / too few fields (names path:line).
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"missing file: {path}")
    out = []
    with open(path, "r", encoding="utf-8", errors="replace") as f:
        for lineno, raw in enumerate(f, 1):
            line = raw.strip()
            if not line or line.startswith("#"):
                continue
            parts = line.replace(",", " ").split()
            if len(parts) < 1 + min_fields:
                raise DatasetError(f"{path}:{lineno}: expected a timestamp and {min_fields} more field(s), got {line!r}")
            try:
                t = float(parts[0])
            except ValueError:
                raise DatasetError(f"{path}:{lineno}: timestamp {parts[0]!r} is not a number") from None
            if not np.isfinite(t):
                raise DatasetError(f"{path}:{lineno}: timestamp {parts[0]!r} is not finite")
            out.append(ListEntry(t, tuple(parts[1:]), lineno))
    return out


def associate(a: np.ndarray, b: np.ndarray, max_dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Greedy one-to-one nearest-timestamp matching (TUM ``associate.py``).

    Args:
        a: ``[N]`` seconds. b: ``[M]`` seconds (neither needs to be sorted).
        max_dt: seconds; pairs with ``|a_i - b_j| < max_dt`` are candidates.

    Returns:
        (ia, ib): ``[K]`` int indices into ``a`` and ``b``, sorted by ``a[ia]``.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.size == 0 or b.size == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    order_b = np.argsort(b, kind="stable")
    bs = b[order_b]
    lo = np.searchsorted(bs, a - max_dt, side="left")
    hi = np.searchsorted(bs, a + max_dt, side="right")
    counts = hi - lo
    ia = np.repeat(np.arange(a.size), counts)
    offs = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    jb_sorted = np.repeat(lo, counts) + offs
    ib = order_b[jb_sorted]
    diff = np.abs(a[ia] - b[ib])
    keep = diff < max_dt
    ia, ib, diff = ia[keep], ib[keep], diff[keep]
    # closest first; ties broken by a's then b's index, as sorting (diff, a, b) tuples does
    order = np.lexsort((ib, ia, diff))
    used_a = np.zeros(a.size, dtype=bool)
    used_b = np.zeros(b.size, dtype=bool)
    out_a, out_b = [], []
    for k in order:
        i, j = ia[k], ib[k]
        if used_a[i] or used_b[j]:
            continue
        used_a[i] = used_b[j] = True
        out_a.append(i)
        out_b.append(j)
    out_a = np.asarray(out_a, dtype=np.int64)
    out_b = np.asarray(out_b, dtype=np.int64)
    s = np.argsort(a[out_a], kind="stable")
    return out_a[s], out_b[s]


def nearest(query: np.ndarray, ref: np.ndarray, max_dt: float) -> np.ndarray:
    """For each ``query`` time the index of the nearest ``ref`` time (sorted ``ref``), or -1 if none within ``max_dt`` s.

    Unlike :func:`associate` a reference entry may serve several queries (ground truth by nearest pose).
    """
    query = np.asarray(query, dtype=np.float64)
    ref = np.asarray(ref, dtype=np.float64)
    if ref.size == 0:
        return np.full(query.shape, -1, dtype=np.int64)
    j = np.clip(np.searchsorted(ref, query), 1, max(ref.size - 1, 1))
    if ref.size == 1:
        best = np.zeros(query.shape, dtype=np.int64)
    else:
        left, right = ref[j - 1], ref[j]
        best = np.where(np.abs(query - left) <= np.abs(right - query), j - 1, j)
    ok = np.abs(ref[best] - query) <= max_dt
    return np.where(ok, best, -1).astype(np.int64)
