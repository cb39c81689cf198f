"""Two-stage Gaussian pruning (paper 3.4, eq. (13)).

Stage 1 (:func:`prune_by_rules`): among Gaussians seen from the current view, delete those with opacity below
``tau_alpha``, largest scale above ``tau_s1`` (metres) or axis ratio max/min above ``tau_s2``.

Faded Gaussians (:func:`prune_faded`, not in the paper): among Gaussians seen from the current view and at least
``age`` keyframes old, delete those whose opacity stayed below ``faded_opacity``. Noisy sensor depth puts stage-2
candidates centimetres off the surface in every view; optimisation fades them (they contradict the surface) but
rarely below ``tau_alpha``, so on a long run in one room the map filled with near-transparent fuzz (42 % of a
50k-Gaussian map below opacity 0.05, removing them changed its PSNR by -0.05 dB: BENCHMARKS.md "Long runs").

Stage 2 (:func:`recheck_observations`): newly added Gaussians are projected into the keyframes of a small window;
an observation is *consistent* when the centre lands inside the image on a static pixel with valid depth and its
camera depth agrees with the sensor depth there within a tolerance, ``tolerance + tolerance_quad * d^2`` at sensor depth
``d`` (a depth camera's noise and disparity step grow with the square of the depth: Kinect v1 at 4 m reads +-5 cm).
Too few consistent observations -> removed. By default a point needs ``min_observations`` of them, so a view where it
is masked, occluded or without depth counts against it; with ``unchecked_neutral`` such views count neither way
(the point needs as many consistent views as there are views that can check it, up to ``min_observations``), and
what removes it is a view that sees through it (the sensor reads a farther surface): a mover's edge mapped as static.
"""
from __future__ import annotations

from typing import Sequence

import torch

from dgslam.geometry.camera import Intrinsics, project
from dgslam.geometry.se3 import inverse, transform_points

Tensor = torch.Tensor


def prune_by_rules(
    opacities: Tensor, scales: Tensor, seen: Tensor, tau_alpha: float, tau_s1: float, tau_s2: float
) -> Tensor:
    """``[N] bool`` Gaussians to delete: ``seen & (o < tau_alpha | max(s) > tau_s1 | max(s)/min(s) > tau_s2)`` (eq. (13)).

    Args: opacities ``[N]`` in (0, 1); scales ``[N, 3]`` metres (activated); seen ``[N]`` bool (visible in the current view).
    """
    smax = scales.max(-1).values
    smin = scales.min(-1).values.clamp_min(1e-12)
    bad = (opacities < tau_alpha) | (smax > tau_s1) | (smax / smin > tau_s2)
    return bad & seen


def prune_faded(opacities: Tensor, birth: Tensor, seen: Tensor, counter: int, faded_opacity: float, age: int) -> Tensor:
    """``[N] bool`` Gaussians to delete: ``seen & (o < faded_opacity) & (birth <= counter - age)``.

    Args: opacities ``[N]`` in (0, 1); birth ``[N]`` long, the keyframe counter at which each was added; seen ``[N]``
    bool; counter: the current keyframe's counter. ``faded_opacity <= 0``: nothing is deleted.
    """
    if faded_opacity <= 0:
        return torch.zeros_like(seen, dtype=torch.bool)
    return seen & (opacities < faded_opacity) & (birth <= counter - age)


def observation_counts(
    means: Tensor,
    depths: Sequence[Tensor],
    statics: Sequence[Tensor],
    poses_c2w: Sequence[Tensor],
    intr: Intrinsics,
    tolerance: float,
    tolerance_quad: float = 0.0,
) -> tuple[Tensor, Tensor]:
    """``([N] long, [N] long)``: per point ``means [N, 3]``, the keyframes that observe it consistently and the
    keyframes that can check it at all.

    Per keyframe: ``depths[k] [H, W]`` metres (0 invalid), ``statics[k] [H, W]`` bool, ``poses_c2w[k] [4, 4]``.
    Nearest-pixel lookup (pixel centres at integers). With ``tol = tolerance + tolerance_quad * d^2`` (metres; ``d``
    the sensor depth at the pixel, ``z`` the point's camera depth), a keyframe *checks* the point when it lands inside
    the image on a static pixel with depth and is not occluded there (``d >= z - tol``); the check is *consistent*
    when ``|z - d| < tol``, a contradiction when the sensor sees through the point (``d >= z + tol``).
    """
    consistent = torch.zeros(means.shape[0], dtype=torch.long, device=means.device)
    checkable = torch.zeros_like(consistent)
    for depth, static, pose in zip(depths, statics, poses_c2w):
        H, W = depth.shape
        pc = transform_points(inverse(pose.to(means.dtype)), means)
        uv, z = project(pc, intr)
        u = torch.round(uv[:, 0]).long()
        v = torch.round(uv[:, 1]).long()
        inside = (z > 0) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
        uc, vc = u.clamp(0, W - 1), v.clamp(0, H - 1)
        d = depth[vc, uc]
        s = static[vc, uc]
        tol = tolerance + tolerance_quad * d * d
        seen = inside & s & (d > 0) & (d >= z - tol)
        checkable += seen.long()
        consistent += (seen & ((z - d).abs() < tol)).long()
    return consistent, checkable


def recheck_observations(
    means: Tensor,
    candidates: Tensor,
    depths: Sequence[Tensor],
    statics: Sequence[Tensor],
    poses_c2w: Sequence[Tensor],
    intr: Intrinsics,
    tolerance: float,
    min_observations: int,
    tolerance_quad: float = 0.0,
    unchecked_neutral: bool = False,
) -> Tensor:
    """``[N] bool`` Gaussians to delete: the ``candidates [N]`` (bool, newly added) with too few consistent
    observations (:func:`observation_counts`): fewer than ``min_observations``; with ``unchecked_neutral``, fewer
    than ``min(min_observations, max(1, checkable))``, so that keyframes which cannot check a point (masked there,
    occluded, out of view, no depth) count neither way and one consistent view suffices when no other can check it."""
    remove = torch.zeros_like(candidates)
    if candidates.any():
        idx = torch.nonzero(candidates)[:, 0]
        c, n = observation_counts(means[idx], depths, statics, poses_c2w, intr, tolerance, tolerance_quad)
        need = torch.full_like(c, int(min_observations))
        if unchecked_neutral:
            need = torch.minimum(need, n.clamp_min(1))
        remove[idx[c < need]] = True
    return remove
