"""CUDA rendering through gsplat (``pip install '.[cuda]'``), behind :func:`dgslam.render.render`.

Convention bridges (ours -> gsplat):

* quaternions xyzw -> wxyz;
* pixel centres: ours are at integer coordinates, gsplat samples pixel ``(i, j)`` at ``(i + 0.5, j + 0.5)``,
  so ``cx, cy`` are shifted by +0.5 in ``Ks``;
* ``render_mode="RGB+ED"``: gsplat's expected depth is turned back into ``depth_sum = ED * alpha`` and
  normalised with our rule (0 where ``alpha <= 1e-6``);
* the background is composited here (``color + (1 - alpha) * background``), not by gsplat;
* pose gradients flow through ``viewmats`` (gsplat differentiates w.r.t. the view matrix).

Known differences from the spec (why ``scripts/check_gsplat.py`` has tolerances): gsplat's footprint radius is
3 sigma rather than our opacity-aware bound, and its EWA clamp is asymmetric around the principal point.
"""
from __future__ import annotations

import functools

import torch

from dgslam.geometry.camera import Intrinsics

Tensor = torch.Tensor


@functools.lru_cache(maxsize=1)
def gsplat_available() -> bool:
    """True when ``import gsplat`` works (it says nothing about CUDA; the caller checks the device)."""
    try:
        import gsplat  # noqa: F401
    except Exception:  # ImportError, or a broken CUDA build raising at import
        return False
    return True


def gsplat_Ks(camera: Intrinsics, dtype, device) -> Tensor:
    """``[1, 3, 3]`` calibration in gsplat's pixel convention (principal point shifted by +0.5)."""
    return torch.tensor(
        [[camera.fx, 0.0, camera.cx + 0.5], [0.0, camera.fy, camera.cy + 0.5], [0.0, 0.0, 1.0]],
        dtype=dtype,
        device=device,
    )[None]


def render_gsplat(
    means: Tensor,
    quats: Tensor,
    scales: Tensor,
    opacities: Tensor,
    sh: Tensor | None,
    camera: Intrinsics,
    world_to_camera: Tensor,
    background: Tensor,
    near: float,
    sh_degree: int,
    colors: Tensor | None = None,
):
    """gsplat version of :func:`dgslam.render.render.render_tensors` (same arguments, same :class:`RenderOutput`)."""
    from gsplat import rasterization

    from dgslam.render.render import RenderOutput, expected_depth

    if means.dtype != torch.float32:
        raise ValueError(f"render backend 'gsplat' needs float32 tensors, got {means.dtype}")
    quats_wxyz = torch.cat([quats[:, 3:4], quats[:, :3]], -1)
    kw = dict(render_mode="RGB+ED", near_plane=float(near), eps2d=0.3, packed=False, rasterize_mode="classic")
    if colors is None:
        k = (sh_degree + 1) ** 2
        col_in, kw["sh_degree"] = sh[:, :k, :].contiguous(), int(sh_degree)
    else:
        col_in = colors
    out_colors, out_alphas, meta = rasterization(
        means, quats_wxyz, scales, opacities, col_in, world_to_camera[None], gsplat_Ks(camera, means.dtype, means.device),
        camera.width, camera.height, **kw,
    )
    rgb = out_colors[0, ..., :3].permute(2, 0, 1)  # [3, H, W]
    alpha = out_alphas[0, ..., 0]
    ed = out_colors[0, ..., 3]
    depth_sum = ed * alpha
    color = rgb + (1.0 - alpha)[None] * background[:, None, None]
    radii = meta.get("radii")
    if radii is not None:
        radii = radii[0]
        if radii.dim() == 2:  # newer gsplat: per-axis radii [N, 2]
            radii = radii.max(-1).values
        radii = radii.to(torch.int32)
    else:
        radii = torch.zeros(means.shape[0], dtype=torch.int32, device=means.device)
    means2d = meta.get("means2d")
    if means2d is not None and means2d.requires_grad:
        means2d.retain_grad()  # [1, N, 2]: RenderOutput.means2d_grad() reshapes its grad to [N, 2]
    return RenderOutput(
        color=color,
        depth=expected_depth(depth_sum, alpha),
        alpha=alpha,
        radii=radii,
        visible=radii > 0,
        means2d=means2d,
        depth_sum=depth_sum,
        backend="gsplat",
    )
