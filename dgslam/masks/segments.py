"""Warp-seeded segment completion (our addition to paper section 3.2; ``masks.segment_fill``).

The depth warp cannot see the part of a slowly moving object that still overlaps itself in every
window keyframe: there D_j still shows the object and the residual is ~0. The parts it does see
are reliable seeds. We cut keyframe i's depth map into depth-continuous segments (4-neighbours are
linked when both depths are valid and differ by less than ``rel_jump`` times the smaller one) and
mark a whole segment dynamic when at least ``min_fraction`` of its voted pixels are marked by the
warp. A free-floating object (balloon, person away from the wall) is one segment and gets filled.
An object touching a static surface with continuous depth (feet on the floor, a box on the floor)
would merge with that large static segment, whose marked fraction is small (so nothing leaks, but
nothing is filled either); with ``concave > 0`` (``masks.segment_concave``) links across a fold of
the surface towards the camera are cut as well (:func:`concave_links`), which separates such an
object from the floor or wall it stands on.
"""
from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components


def concave_links(points: np.ndarray, valid: np.ndarray, axis: int, baseline: int, threshold: float) -> np.ndarray:
    """Which 4-neighbour links along ``axis`` cross a concave fold of the surface.

    For the link between pixels a and b = a + 1 (along ``axis``), the unit tangents
    ``t_l = unit(P[a] - P[a - k])`` and ``t_r = unit(P[b + k] - P[b])`` (k = ``baseline``) are compared:
    the surface folds towards the camera (concave, seen from the camera: a box standing on the floor,
    a foot on the floor, the floor meeting a wall) when ``(t_r - t_l) . v > threshold``, with ``v`` the
    unit vector from the link to the camera. A plane gives ``t_r = t_l`` (the points of a scanline on a
    plane lie on one line), a convex edge (the top of a box) a negative value.

    Args:
        points: ``[H, W, 3]`` camera points.
        valid: ``[H, W]`` bool.
        axis: 1 = links (y, x)-(y, x+1); 0 = links (y, x)-(y+1, x).
        baseline: pixels k.
        threshold: in [0, 2].
    Returns:
        ``[H, W-1]`` (axis 1) or ``[H-1, W]`` (axis 0) bool; False where a tangent end is invalid.
    """
    P = points if axis == 1 else points.transpose(1, 0, 2)
    V = valid if axis == 1 else valid.T
    H, W = V.shape
    k = int(baseline)
    out = np.zeros((H, W - 1), bool)
    if W < 2 * k + 2:
        return out if axis == 1 else out.T
    a = slice(k, W - 1 - k)  # a in [k, W-2-k], b = a + 1 <= W-1-k
    Pa, Pb = P[:, k:W - 1 - k], P[:, k + 1:W - k]
    Pl, Pr = P[:, 0:W - 1 - 2 * k], P[:, 2 * k + 1:W]
    ok = V[:, k:W - 1 - k] & V[:, k + 1:W - k] & V[:, 0:W - 1 - 2 * k] & V[:, 2 * k + 1:W]

    def unit(x):
        return x / np.maximum(np.linalg.norm(x, axis=-1, keepdims=True), 1e-12)

    tl, tr = unit(Pa - Pl), unit(Pr - Pb)
    v = unit(-(Pa + Pb))
    out[:, a] = ok & (((tr - tl) * v).sum(-1) > threshold)
    return out if axis == 1 else out.T


def depth_segments(depth: np.ndarray, rel_jump: float, intr=None, concave: float = 0.0,
                   baseline: int = 3) -> tuple[np.ndarray, int]:
    """Connected components of depth-continuous pixels, optionally cut at concave folds.

    Args:
        depth: ``[H, W]`` metres, 0 = invalid.
        rel_jump: neighbours whose depths differ by more than ``rel_jump * min(d_a, d_b)`` are not linked.
        intr: :class:`dgslam.geometry.camera.Intrinsics` of ``depth``; needed when ``concave > 0``.
        concave: > 0: links across a concave fold (:func:`concave_links` with this threshold) are cut too.
        baseline: pixels; tangent length of the fold test.
    Returns:
        (labels ``[H, W]`` int, -1 for invalid pixels, else 0..n-1; n).
    """
    H, W = depth.shape
    d = depth.astype(np.float64)
    valid = d > 0
    idx = np.arange(H * W).reshape(H, W)
    cut_h = cut_v = None
    if concave > 0:
        if intr is None:
            raise ValueError("depth_segments: concave > 0 needs the intrinsics")
        v, u = np.mgrid[0:H, 0:W].astype(np.float64)
        P = np.stack([(u - intr.cx) / intr.fx * d, (v - intr.cy) / intr.fy * d, d], -1)
        cut_h = concave_links(P, valid, 1, baseline, concave)
        cut_v = concave_links(P, valid, 0, baseline, concave)

    def links(a, b, ia, ib, cut):
        ok = (a > 0) & (b > 0) & (np.abs(a - b) <= rel_jump * np.minimum(a, b))
        if cut is not None:
            ok &= ~cut
        return ia[ok], ib[ok]

    r0, r1 = links(d[:, :-1], d[:, 1:], idx[:, :-1], idx[:, 1:], cut_h)
    c0, c1 = links(d[:-1, :], d[1:, :], idx[:-1, :], idx[1:, :], cut_v)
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
