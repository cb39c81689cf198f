"""Carrying dynamic labels forward from the window keyframes (our addition to paper section 3.2; ``masks.propagate``).

The depth warp only sees the part of a moving object that has left the place it occupied in the
window keyframes. A slowly moving object (a box pushed across the floor, a person turning on the
spot, an object stopping at a turn) overlaps itself in every window keyframe, so most of it shows
a residual near zero and is missed; the same holds for an object whose leading edge has left the
image. What the window keyframes *did* detect is still informative: pixel p of keyframe i is
warped (static-world assumption, as for the residual) to pixel q of keyframe j; if keyframe j
marked q dynamic and its depth there agrees with the warped depth within a tolerance, then the 3D
point seen at p sits on the surface keyframe j saw as a moving object. Either the object is still
there (the self-overlap case) or a static surface appeared exactly where the object's surface
was, which happens only along contact lines (feet on the floor). Such a pixel is labelled dynamic.

Revealed background is not labelled: where the object has left, i sees the surface behind it,
which lies behind the object's surface in j (residual ``D_j(q) - z_ij`` negative, beyond the
tolerance). A false alarm must not sustain itself: every label has an age, 0 where the keyframe
has direct evidence (its own depth-warp detection or semantic prior), else one more than the
youngest label it inherited; labels older than ``masks.propagate_max_age`` keyframes are dropped,
so a label lives at most that many keyframes past its last direct evidence.

Rounding: the warped pixel is rounded half up (``floor(u + 0.5)``) and read there only, like the
``nearest`` residual without a search radius.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from dgslam.geometry.camera import Intrinsics
from dgslam.masks.depth_warp import relative_pose, warp_pixels

Tensor = torch.Tensor


def propagate_labels(
    depth_i: Tensor,
    pose_i: Tensor,
    depths_j: Tensor,
    poses_j: Tensor,
    ages_j: Tensor,
    intr: Intrinsics,
    tolerance: float,
    max_age: int,
) -> Tensor:
    """Label ages keyframe i inherits from the window keyframes.

    Args:
        depth_i: ``[H, W]`` metres, 0 = invalid.
        pose_i: ``[4, 4]`` camera-to-world.
        depths_j: ``[N, H, W]`` metres of the window keyframes.
        poses_j: ``[N, 4, 4]`` camera-to-world.
        ages_j: ``[N, H, W]`` int label ages of the window keyframes: 0 = direct evidence in that
            keyframe, a > 0 = inherited a keyframes after the last direct evidence, -1 = static.
            A bool mask is read as age 0 where True.
        tolerance: dimensionless; ``|D_j(q) - z_ij| <= tolerance * z_ij`` counts as the same surface.
        max_age: labels older than this (after the +1 of this step) are dropped.
    Returns:
        ``[H, W]`` int64 ages: the smallest ``age_j(q) + 1`` over the pairs that pass, -1 where none does.
    """
    H, W = depth_i.shape
    N = depths_j.shape[0]
    none = torch.full((H, W), -1, dtype=torch.long, device=depth_i.device)
    if N == 0:
        return none
    if ages_j.shape != depths_j.shape:
        raise ValueError(f"ages_j is {list(ages_j.shape)}, depths_j is {list(depths_j.shape)}")
    ages_j = as_ages(ages_j)
    T_ji = relative_pose(pose_i.double(), poses_j.double()).to(depth_i.dtype)
    uv, z = warp_pixels(depth_i, T_ji, intr)
    ui = torch.floor(uv[..., 0] + 0.5).long()
    vi = torch.floor(uv[..., 1] + 0.5).long()
    ok = (depth_i > 0)[None] & (z > 1e-6) & (ui >= 0) & (ui <= W - 1) & (vi >= 0) & (vi <= H - 1)
    idx = (vi.clamp(0, H - 1) * W + ui.clamp(0, W - 1)).reshape(N, -1)
    d = torch.gather(depths_j.reshape(N, -1), 1, idx).reshape(N, H, W)
    a = torch.gather(ages_j.reshape(N, -1), 1, idx).reshape(N, H, W)
    same = (d > 0) & ((d - z).abs() <= tolerance * z)
    new_age = a + 1
    passing = ok & (a >= 0) & same & (new_age <= max_age)
    big = torch.iinfo(torch.long).max
    cand = torch.where(passing, new_age, torch.full_like(new_age, big))
    # the minimum over the N window keyframes as N - 1 elementwise minima: torch's CPU amin(0) of an int64
    # [N, H, W] took ~40 ms at 320 x 240, 60x as long (the float reduction is fast)
    best = cand[0]
    for k in range(1, N):
        best = torch.minimum(best, cand[k])
    return torch.where(best == big, none, best)


def as_ages(mask: Tensor) -> Tensor:
    """A bool mask (True = direct evidence, age 0) or an int age map -> int64 ages (-1 = static)."""
    if mask.dtype == torch.bool:
        return torch.where(mask, 0, -1).to(torch.long)
    return mask.to(torch.long)


def propagate_labels_reference(depth_i, pose_i, depths_j, poses_j, ages_j, intr: Intrinsics, tolerance: float,
                               max_age: int) -> Tensor:
    """Per-pixel loop twin of :func:`propagate_labels` (float64), for tests on small images."""
    H, W = depth_i.shape
    Di = depth_i.double().cpu().numpy()
    out = torch.full((H, W), -1, dtype=torch.long)
    Pi = pose_i.double().cpu().numpy()
    for Dj, Pj, Aj in zip(depths_j, poses_j, ages_j):
        T = np.linalg.inv(Pj.double().cpu().numpy()) @ Pi
        Djn, Ajn = Dj.double().cpu().numpy(), as_ages(Aj).cpu().numpy()
        for y in range(H):
            for x in range(W):
                d = Di[y, x]
                if d <= 0:
                    continue
                q = T @ np.array([(x - intr.cx) / intr.fx * d, (y - intr.cy) / intr.fy * d, d, 1.0])
                zq = float(q[2])
                if zq <= 1e-6:
                    continue
                u = math.floor(intr.fx * q[0] / zq + intr.cx + 0.5)
                v = math.floor(intr.fy * q[1] / zq + intr.cy + 0.5)
                if not (0 <= u < W and 0 <= v < H):
                    continue
                age = int(Ajn[v, u])
                if age < 0 or age + 1 > max_age or Djn[v, u] <= 0 or abs(Djn[v, u] - zq) > tolerance * zq:
                    continue
                if out[y, x] < 0 or age + 1 < out[y, x]:
                    out[y, x] = age + 1
    return out
