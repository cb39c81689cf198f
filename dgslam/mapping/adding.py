"""Adaptive Gaussian adding (paper 3.4, after Point-SLAM): candidate pixels, colour-gradient radius, radius check.

Two stages pick candidate pixels of a keyframe:

1. ``stage 1`` uniform samples (every ``uniform_stride`` pixels) over regions the map has never seen
   (accumulated opacity below ``unseen_opacity``);
2. ``stage 2`` under-fitting pixels: accumulated opacity below ``add_opacity_threshold`` or
   ``|rendered depth - sensor depth| > add_depth_threshold``.

Only static pixels (motion mask) with valid depth are candidates. Each candidate gets an insertion radius from
the colour gradient (small where textured, large where flat) and is dropped when an existing Gaussian lies within
that radius (:func:`far_from_existing`, a scipy cKDTree on CPU) or when an earlier accepted candidate does
(:func:`thin_candidates`, greedy in pixel order, so the result is deterministic).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from scipy.spatial import cKDTree

from dgslam.gaussians.sh import rgb_to_sh_dc
from dgslam.geometry.camera import Intrinsics, backproject
from dgslam.geometry.se3 import transform_points

Tensor = torch.Tensor


def color_gradient_magnitude(rgb: Tensor) -> Tensor:
    """``[3, H, W]`` in [0, 1] -> ``[H, W]`` grey-level gradient magnitude per pixel (central differences)."""
    grey = (0.299 * rgb[0] + 0.587 * rgb[1] + 0.114 * rgb[2])[None, None]
    kx = torch.tensor([[[[-0.5, 0.0, 0.5]]]], dtype=rgb.dtype, device=rgb.device)
    gx = F.conv2d(F.pad(grey, (1, 1, 0, 0), mode="replicate"), kx)
    gy = F.conv2d(F.pad(grey, (0, 0, 1, 1), mode="replicate"), kx.transpose(-1, -2))
    return torch.sqrt(gx * gx + gy * gy)[0, 0]


def insertion_radius(rgb: Tensor, radius_min: float, radius_max: float, grad_low: float, grad_high: float) -> Tensor:
    """Per-pixel insertion radius ``[H, W]`` (metres): ``radius_max`` at gradient <= ``grad_low``, ``radius_min`` at >= ``grad_high``, linear between."""
    if not (0 < radius_min <= radius_max):
        raise ValueError(f"mapping.radius_min/radius_max must satisfy 0 < min <= max, got {radius_min}, {radius_max}")
    if not grad_high > grad_low:
        raise ValueError(f"mapping.grad_high ({grad_high}) must exceed mapping.grad_low ({grad_low})")
    g = color_gradient_magnitude(rgb)
    t = ((g - grad_low) / (grad_high - grad_low)).clamp(0.0, 1.0)
    return radius_max - t * (radius_max - radius_min)


def far_from_existing(candidates: np.ndarray, radii: np.ndarray, existing: np.ndarray) -> np.ndarray:
    """``[M] bool``: candidate ``i`` has no existing point strictly within ``radii[i]`` (cKDTree).

    Args: candidates ``[M, 3]``, radii ``[M]`` metres, existing ``[N, 3]`` (world, metres).
    """
    if len(existing) == 0 or len(candidates) == 0:
        return np.ones(len(candidates), dtype=bool)
    tree = cKDTree(existing)
    d, _ = tree.query(candidates, k=1, distance_upper_bound=float(radii.max()))
    return ~(d < radii)


def far_from_existing_reference(candidates: np.ndarray, radii: np.ndarray, existing: np.ndarray) -> np.ndarray:
    """Brute-force twin of :func:`far_from_existing` (all pairs)."""
    if len(existing) == 0:
        return np.ones(len(candidates), dtype=bool)
    d = np.sqrt(((candidates[:, None, :] - existing[None, :, :]) ** 2).sum(-1)).min(1)
    return ~(d < radii)


def thin_candidates(candidates: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Greedy thinning in index order -> ``[M] bool`` accepted.

    Candidate ``i`` is accepted when no earlier *accepted* candidate ``j < i`` lies strictly within ``radii[j]``;
    an accepted candidate suppresses everything within its own radius.
    """
    m = len(candidates)
    keep = np.zeros(m, dtype=bool)
    if m == 0:
        return keep
    tree = cKDTree(candidates)
    suppressed = np.zeros(m, dtype=bool)
    neigh = tree.query_ball_point(candidates, r=radii)  # closed ball; strictness fixed below
    for i in range(m):
        if suppressed[i]:
            continue
        keep[i] = True
        nb = np.asarray(neigh[i], dtype=np.int64)
        if len(nb):
            nb = nb[nb > i]
            if len(nb):
                d = np.sqrt(((candidates[nb] - candidates[i]) ** 2).sum(-1))
                suppressed[nb[d < radii[i]]] = True
    return keep


def thin_candidates_reference(candidates: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Brute-force twin of :func:`thin_candidates`."""
    keep = np.zeros(len(candidates), dtype=bool)
    for i in range(len(candidates)):
        ok = True
        for j in np.nonzero(keep[:i])[0]:
            if np.sqrt(((candidates[i] - candidates[j]) ** 2).sum()) < radii[j]:
                ok = False
                break
        keep[i] = ok
    return keep


@dataclass
class Candidates:
    """Candidate pixels of one keyframe: ``pixels [M]`` flat indices, ``stage [M]`` (1 or 2)."""

    pixels: Tensor
    stage: Tensor


def candidate_pixels(
    alpha: Tensor | None,
    rendered_depth: Tensor | None,
    depth: Tensor,
    static: Tensor,
    unseen_opacity: float,
    uniform_stride: int,
    add_opacity_threshold: float,
    add_depth_threshold: float,
    add_stride: int,
) -> Candidates:
    """Stage 1 + stage 2 candidate pixels (flat indices into ``[H, W]``, ascending, no duplicates).

    ``alpha``/``rendered_depth`` ``[H, W]`` are the render of the current map at this keyframe (None = empty map:
    every pixel is never-seen). ``depth [H, W]`` sensor metres (0 invalid), ``static [H, W]`` bool.
    """
    H, W = depth.shape
    dev = depth.device
    ok = static & (depth > 0)
    v, u = torch.meshgrid(torch.arange(H, device=dev), torch.arange(W, device=dev), indexing="ij")
    if alpha is None:
        unseen = torch.ones(H, W, dtype=torch.bool, device=dev)
        under = torch.zeros(H, W, dtype=torch.bool, device=dev)
    else:
        unseen = alpha < unseen_opacity
        resid = (rendered_depth - depth).abs()
        under = (alpha < add_opacity_threshold) | (resid > add_depth_threshold)
        under &= ~unseen
    grid1 = (u % uniform_stride == 0) & (v % uniform_stride == 0)
    grid2 = (u % add_stride == 0) & (v % add_stride == 0)
    s1 = ok & unseen & grid1
    s2 = ok & under & grid2
    stage = torch.zeros(H, W, dtype=torch.long, device=dev)
    stage[s2] = 2
    stage[s1] = 1
    flat = torch.nonzero(stage.reshape(-1) > 0)[:, 0]
    return Candidates(pixels=flat, stage=stage.reshape(-1)[flat])


def novelty(alpha: Tensor, depth: Tensor, static: Tensor, opacity_threshold: float) -> float:
    """Fraction of the static pixels with depth ``[H, W]`` that the map's render does not cover: accumulated opacity
    ``alpha [H, W]`` below ``opacity_threshold`` (never seen or thinly seen: the view's new part). 1.0 when no pixel
    qualifies. Depth residuals are left out on purpose: sensor noise and silhouettes put a fifth to a half of a
    well-mapped view's pixels beyond a few centimetres (BENCHMARKS.md "Speed"), so they do not say what is new."""
    ok = static & (depth > 0)
    n = int(ok.sum())
    if n == 0:
        return 1.0
    return float(((alpha < opacity_threshold) & ok).sum()) / n


def knn_scales(new_points: np.ndarray, existing: np.ndarray, k: int, scale_min: float, scale_max: float) -> np.ndarray:
    """Mean distance from each new point to its ``k`` nearest neighbours among new + existing points ``[M]`` (metres, clamped)."""
    allp = np.concatenate([existing, new_points], 0) if len(existing) else new_points
    if len(allp) < 2:
        return np.full(len(new_points), scale_max)
    kk = min(k + 1, len(allp))
    d, _ = cKDTree(allp).query(new_points, k=kk)
    d = np.atleast_2d(d)[:, 1:]  # drop the point itself (distance 0)
    return np.clip(d.mean(1), scale_min, scale_max)


def new_gaussian_params(
    points: Tensor, rgb: Tensor, scales: Tensor, opacity: float
) -> dict[str, Tensor]:
    """Raw GaussianMap parameters of isotropic Gaussians (paper 3.4 initialisation).

    points ``[M, 3]`` world metres, rgb ``[M, 3]`` in [0, 1], scales ``[M]`` metres; identity rotation; opacity given.
    """
    m = points.shape[0]
    quats = torch.zeros(m, 4, dtype=points.dtype, device=points.device)
    quats[:, 3] = 1.0
    op = torch.full((m,), float(opacity), dtype=points.dtype, device=points.device).clamp(1e-6, 1 - 1e-6)
    return dict(
        means=points,
        log_scales=torch.log(scales)[:, None].expand(m, 3).contiguous(),
        quats=quats,
        opacity_logits=torch.logit(op),
        sh_dc=rgb_to_sh_dc(rgb)[:, None, :],
        sh_rest=torch.zeros(m, 15, 3, dtype=points.dtype, device=points.device),
    )


def backproject_pixels(depth: Tensor, intr: Intrinsics, pose_c2w: Tensor, pixels: Tensor) -> Tensor:
    """World points ``[M, 3]`` of flat pixel indices ``pixels [M]`` of ``depth [H, W]`` seen from ``pose_c2w [4, 4]``."""
    pts_cam = backproject(depth, intr).reshape(-1, 3)[pixels]
    return transform_points(pose_c2w.to(pts_cam.dtype), pts_cam)
