"""Warp-seeded segment completion (our addition to paper section 3.2; ``masks.segment_fill``).

The depth warp cannot see the part of a slowly moving object that still overlaps itself in every
window keyframe: there D_j still shows the object and the residual is ~0. The parts it does see
are reliable seeds. We cut keyframe i's depth map into depth-continuous segments (4-neighbours are
linked when both depths are valid and differ by less than ``rel_jump`` times the smaller one) and
mark a whole segment dynamic when at least ``min_fraction`` of its voted pixels are marked by the
warp. A free-floating object (balloon, person away from the wall) is one segment and gets filled;
an object touching a static surface with continuous depth (feet on the floor, a box on the floor)
merges with that large static segment, whose marked fraction is small, so nothing leaks.
"""
from __future__ import annotations

import numpy as np


def depth_segments(depth: np.ndarray, rel_jump: float) -> tuple[np.ndarray, int]:
    """Connected components of depth-continuous pixels.

    Args:
        depth: ``[H, W]`` metres, 0 = invalid.
        rel_jump: neighbours whose depths differ by more than ``rel_jump * min(d_a, d_b)`` are not linked.
    Returns:
        (labels ``[H, W]`` int, -1 for invalid pixels, else 0..n-1; n).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    H, W = depth.shape
    d = depth.astype(np.float64)
    valid = d > 0
    idx = np.arange(H * W).reshape(H, W)

    def links(a, b, ia, ib):
        ok = (a > 0) & (b > 0) & (np.abs(a - b) <= rel_jump * np.minimum(a, b))
        return ia[ok], ib[ok]

    r0, r1 = links(d[:, :-1], d[:, 1:], idx[:, :-1], idx[:, 1:])
    c0, c1 = links(d[:-1, :], d[1:, :], idx[:-1, :], idx[1:, :])
    rows = np.concatenate([r0, c0])
    cols = np.concatenate([r1, c1])
    g = coo_matrix((np.ones(rows.size, np.int8), (rows, cols)), shape=(H * W, H * W))
    _, lab = connected_components(g, directed=False)
    lab = lab.reshape(H, W)
    # renumber the valid pixels' components densely, invalid pixels -1
    out = np.full((H, W), -1, np.int64)
    uniq, inv = np.unique(lab[valid], return_inverse=True)
    out[valid] = inv
    return out, int(uniq.size)


def fill_segments(dynamic: np.ndarray, voted: np.ndarray, depth: np.ndarray, rel_jump: float, min_fraction: float) -> np.ndarray:
    """Grow the warp mask ``dynamic [H, W]`` bool over the depth segments it mostly covers.

    Args:
        dynamic: warp mask (True = dynamic).
        voted: ``[H, W]`` bool, pixels at least one window keyframe could judge.
        depth: ``[H, W]`` metres of keyframe i.
        rel_jump: see :func:`depth_segments`.
        min_fraction: a segment is filled when marked voted pixels / voted pixels >= this.
    Returns:
        ``[H, W]`` bool, ``dynamic`` plus the filled segments.
    """
    labels, n = depth_segments(depth, rel_jump)
    return fill_labelled(dynamic, voted, labels, n, min_fraction)


def fill_labelled(dynamic: np.ndarray, voted: np.ndarray, labels: np.ndarray, n: int, min_fraction: float) -> np.ndarray:
    """:func:`fill_segments` over segments already computed by :func:`depth_segments` (``labels [H, W]``, ``n``)."""
    if n == 0:
        return dynamic.copy()
    inside = labels >= 0
    lab = labels[inside]
    n_voted = np.bincount(lab, weights=voted[inside].astype(np.float64), minlength=n)
    n_dyn = np.bincount(lab, weights=(dynamic & voted)[inside].astype(np.float64), minlength=n)
    fill = (n_dyn > 0) & (n_dyn >= min_fraction * np.maximum(n_voted, 1))
    out = dynamic.copy()
    out[inside] |= fill[lab]
    return out
