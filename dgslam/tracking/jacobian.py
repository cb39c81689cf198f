"""Analytic pose Jacobian of a rendered colour and depth image, through the projection.

A pixel ``p`` of the render at world-to-camera pose ``T`` sees the surface point ``X = depth(p) K^-1 [p, 1]`` (camera
coordinates). Under the project's left twist ``T' = exp(xi) T`` (:mod:`dgslam.geometry.se3`, ``xi = [v, w]``) that
point moves to ``X' = X + v + w x X`` and lands at ``pi(X')``; to first order the render at ``T'`` is the render at
``T`` carried along with it (an opaque surface; visibility changes and footprint changes are second order), so

    d colour(p) / d xi = [b, X x b]   with   b = -(g_u du/dX + g_v dv/dX)                (3 channels)
    d depth(p) / d xi  = [b, X x b]   with   b = e_z - (d_u du/dX + d_v dv/dX)

where ``(g_u, g_v)`` / ``(d_u, d_v)`` are the image gradients of the rendered colour / depth and
``du/dX = [fx/z, 0, -fx x/z^2]``, ``dv/dX = [0, fy/z, -fy y/z^2]``. (A row vector ``a`` times ``[I, -[X]x]`` is
``[a, X x a]``.) Pixels where that linearisation fails are marked invalid: low accumulated opacity, no rendered
depth, a neighbour off the surface, or a depth discontinuity (occlusion edge) within the central-difference stencil.

:func:`render_pose_jacobian` is checked against central finite differences of the real render in
``tests/test_fine_gauss_newton.py``.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from dgslam.geometry.camera import Intrinsics, backproject

Tensor = torch.Tensor


@dataclass
class PoseJacobian:
    """Per-pixel pose Jacobians of a render: ``color [3, H, W, 6]``, ``depth [H, W, 6]``, ``valid [H, W]`` bool."""

    color: Tensor
    depth: Tensor
    valid: Tensor


def central_gradient(img: Tensor) -> tuple[Tensor, Tensor]:
    """Central differences of ``img [..., H, W]`` -> ``(d/du, d/dv)``, each ``[..., H, W]`` (0 on the border)."""
    gu = torch.zeros_like(img)
    gv = torch.zeros_like(img)
    gu[..., :, 1:-1] = 0.5 * (img[..., :, 2:] - img[..., :, :-2])
    gv[..., 1:-1, :] = 0.5 * (img[..., 2:, :] - img[..., :-2, :])
    return gu, gv


def _neighbours_ok(ok: Tensor) -> Tensor:
    """``[H, W]`` bool: the pixel and its four stencil neighbours are ``ok`` (False on the border)."""
    out = torch.zeros_like(ok)
    out[1:-1, 1:-1] = (ok[1:-1, 1:-1] & ok[1:-1, 2:] & ok[1:-1, :-2] & ok[2:, 1:-1] & ok[:-2, 1:-1])
    return out


def render_pose_jacobian(color: Tensor, depth: Tensor, alpha: Tensor, intr: Intrinsics, alpha_min: float = 0.5,
                         edge_ratio: float = 0.05) -> PoseJacobian:
    """Jacobians of a render w.r.t. the left twist of its world-to-camera pose (see the module docstring).

    Args:
        color: ``[3, H, W]`` rendered colour; depth: ``[H, W]`` rendered expected depth (metres, 0 = none);
        alpha: ``[H, W]`` accumulated opacity; intr: the render's intrinsics.
        alpha_min: pixels (and stencil neighbours) below this opacity are invalid.
        edge_ratio: a depth step between stencil neighbours above this fraction of the depth marks an occlusion edge
            (invalid).
    Returns:
        :class:`PoseJacobian` (zeros where invalid).
    """
    H, W = depth.shape
    if color.shape != (3, H, W) or alpha.shape != (H, W):
        raise ValueError(f"render_pose_jacobian: colour {tuple(color.shape)}, depth {tuple(depth.shape)}, alpha "
                         f"{tuple(alpha.shape)} do not match")
    surf = (alpha > alpha_min) & (depth > 0)
    valid = _neighbours_ok(surf)
    du, dv = central_gradient(depth)
    z = depth.clamp_min(1e-6)
    valid &= (du.abs() * 2 <= edge_ratio * z) & (dv.abs() * 2 <= edge_ratio * z)
    X = backproject(depth, intr)  # [H, W, 3]
    x, y = X[..., 0], X[..., 1]
    # du/dX and dv/dX as [H, W, 3]
    zero = torch.zeros_like(z)
    dudX = torch.stack([intr.fx / z, zero, -intr.fx * x / (z * z)], -1)
    dvdX = torch.stack([zero, intr.fy / z, -intr.fy * y / (z * z)], -1)
    gu, gv = central_gradient(color)  # [3, H, W]
    b_col = -(gu[..., None] * dudX + gv[..., None] * dvdX)  # [3, H, W, 3]
    ez = torch.zeros_like(X)
    ez[..., 2] = 1.0
    b_dep = ez - (du[..., None] * dudX + dv[..., None] * dvdX)  # [H, W, 3]
    Jc = torch.cat([b_col, torch.linalg.cross(X.expand_as(b_col), b_col, dim=-1)], -1)
    Jd = torch.cat([b_dep, torch.linalg.cross(X, b_dep, dim=-1)], -1)
    m = valid.to(Jc.dtype)[..., None]
    return PoseJacobian(Jc * m, Jd * m, valid)
