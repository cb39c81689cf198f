"""CUDA rendering through gsplat (``pip install '.[cuda]'``), behind :func:`dgslam.render.render`.

Convention bridges (ours -> gsplat):

* quaternions xyzw -> wxyz;
* pixel centres: ours are at integer coordinates, gsplat samples pixel ``(i, j)`` at ``(i + 0.5, j + 0.5)``,
  so ``cx, cy`` are shifted by +0.5 in ``Ks``;
* ``render_mode="RGB+ED"``: gsplat's expected depth is turned back into ``depth_sum = ED * alpha`` and
  normalised with our rule (0 where ``alpha <= 1e-6``);
* the background is composited here (``color + (1 - alpha) * background``), not by gsplat;
* pose gradients flow through ``viewmats`` (gsplat differentiates w.r.t. the view matrix).

What the two do not share, and why it does not change a render of our maps (checked on the CPU against gsplat's
own pure-torch stages, tests/test_gsplat_reference.py, and on a GPU by scripts/check_gpu.sh):

* footprint: gsplat bins a Gaussian to the tiles of its per-axis box (``3.33 sigma``, or the opacity-aware
  ``sqrt(2 ln(255 o)) sigma`` in its CUDA projection), ours to the square of half-size ``sqrt(2 ln(255 o)
  lambda_max)``. Both boxes hold every pixel where ``alpha >= 1/255`` (for opacities below 0.9996), and only those
  pixels composite, so the images agree;
* the EWA Jacobian's clamp: gsplat clamps ``x/z`` to ``[-(cx + 0.3 W/2)/fx, (W - cx + 0.3 W/2)/fx]``, asymmetric
  when the principal point is off centre; ours to ``+-1.3 W/(2 fx)``. Equal for Gaussians whose centre projects
  inside the image widened by 15 %; it changes only the footprint of Gaussians far outside the view;
* the alpha clamp: gsplat ``min(0.999, o exp(-sigma))``, ours (3DGS) ``min(0.99, ...)``: they differ only where a
  Gaussian of opacity above 0.99 covers a pixel with ``o exp(-sigma) > 0.99`` (the map's opacities may reach that:
  such a pixel is a little more opaque on the GPU);
* compositing stops where the transmittance would reach ``<= 1e-4`` (gsplat) or ``< 1e-4`` (ours): a tie of measure
  zero.
"""
from __future__ import annotations

import functools

import torch

from dgslam.geometry.camera import Intrinsics
from dgslam.render.output import RenderOutput, expected_depth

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


def gsplat_inputs(
    means: Tensor,
    quats: Tensor,
    scales: Tensor,
    opacities: Tensor,
    sh: Tensor | None,
    camera: Intrinsics,
    world_to_camera: Tensor,
    near: float,
    sh_degree: int,
    colors: Tensor | None = None,
) -> dict:
    """The keyword arguments of ``gsplat.rasterization`` for one render (the bridges of the module docstring).

    Shapes as :func:`dgslam.render.render.render_tensors`; the result holds ``means [N, 3]``, ``quats [N, 4]``
    (wxyz), ``scales [N, 3]``, ``opacities [N]``, ``colors`` (``[N, K, 3]`` SH or ``[N, 3]``), ``viewmats [1, 4, 4]``
    (T_cw), ``Ks [1, 3, 3]`` (principal point + 0.5), ``width``, ``height`` and the options.
    """
    kw = dict(render_mode="RGB+ED", near_plane=float(near), eps2d=0.3, packed=False, rasterize_mode="classic")
    if colors is None:
        k = (sh_degree + 1) ** 2
        col_in, kw["sh_degree"] = sh[:, :k, :].contiguous(), int(sh_degree)
    else:
        col_in = colors
    return dict(means=means, quats=torch.cat([quats[:, 3:4], quats[:, :3]], -1), scales=scales, opacities=opacities,
                colors=col_in, viewmats=world_to_camera[None], Ks=gsplat_Ks(camera, means.dtype, means.device),
                width=camera.width, height=camera.height, **kw)


def from_gsplat(out_colors: Tensor, out_alphas: Tensor, meta: dict, background: Tensor, n: int):
    """``gsplat.rasterization``'s outputs (``[1, H, W, 4]`` RGB + expected depth, ``[1, H, W, 1]``) -> our
    :class:`dgslam.render.output.RenderOutput` (background composited, expected depth by our rule)."""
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
        radii = torch.zeros(n, dtype=torch.int32, device=alpha.device)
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

    if means.dtype != torch.float32:
        raise ValueError(f"render backend 'gsplat' needs float32 tensors, got {means.dtype}")
    args = gsplat_inputs(means, quats, scales, opacities, sh, camera, world_to_camera, near, sh_degree, colors)
    out_colors, out_alphas, meta = rasterization(**args)
    return from_gsplat(out_colors, out_alphas, meta, background, means.shape[0])
