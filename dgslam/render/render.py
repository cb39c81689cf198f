"""The one render call: a Gaussian map seen from a camera pose -> colour, expected depth, accumulated opacity.

Pipeline (torch / cpu backends): :func:`dgslam.render.projection.project_gaussians` (3D -> 2D, autograd) ->
SH colours (:mod:`dgslam.gaussians.sh`) -> :func:`dgslam.render.rasterize.rasterize` (2D -> image). The gsplat
backend (:mod:`dgslam.render.gsplat_backend`) does all of it in CUDA. The math is the shared render spec.

Pose gradients: ``world_to_camera`` is the world-to-camera matrix T_cw and may require grad. For 6-DoF pose
optimisation use the project's left perturbation (``dgslam.geometry.se3``)::

    xi = torch.zeros(6, requires_grad=True)                 # [v (m), w (rad)], applied on the LEFT
    out = render(gmap, camera, se3.se3_exp(xi) @ T_cw0)     # T_cw = exp(xi) @ T_cw0: a camera-frame twist
    loss = (out.color - target).abs().mean(); loss.backward()   # xi.grad
"""
from __future__ import annotations

import torch

from dgslam.gaussians.sh import sh_to_color
from dgslam.geometry.camera import Intrinsics
from dgslam.render.config import RenderConfig
from dgslam.render.cpu_kernel import cpu_kernel_available
from dgslam.render.gsplat_backend import gsplat_available, render_gsplat
from dgslam.render.output import RenderOutput, expected_depth
from dgslam.render.projection import camera_center, project_gaussians
from dgslam.render.rasterize import rasterize

Tensor = torch.Tensor

BACKENDS = ("auto", "torch", "cpu", "gsplat")


def resolve_backend(backend: str, device: torch.device) -> str:
    """``auto`` -> ``gsplat`` on CUDA when gsplat imports, else ``cpu`` when the kernel builds, else ``torch``.

    An explicit ``cpu`` is returned as is (the rasterizer itself falls back to torch with one warning).
    An explicit ``gsplat`` without CUDA / gsplat raises ``RuntimeError``.
    """
    if backend not in BACKENDS:
        raise ValueError(f"render backend {backend!r} unknown; expected one of {BACKENDS} (config key render.backend)")
    device = torch.device(device)
    if backend == "gsplat":
        if device.type != "cuda" or not gsplat_available():
            raise RuntimeError(
                f"render backend 'gsplat' needs CUDA tensors and the gsplat package (pip install '.[cuda]'); "
                f"got device {device}, gsplat importable: {gsplat_available()}"
            )
        return "gsplat"
    if backend != "auto":
        return backend
    if device.type == "cuda":
        if gsplat_available():
            return "gsplat"
        return "torch"
    if device.type == "cpu" and _cpu_kernel_available():
        return "cpu"
    return "torch"


def _cpu_kernel_available() -> bool:
    return bool(cpu_kernel_available())


def render_tensors(
    means: Tensor,
    quats: Tensor,
    scales: Tensor,
    opacities: Tensor,
    sh: Tensor | None,
    camera: Intrinsics,
    world_to_camera: Tensor,
    background: Tensor | None = None,
    backend: str = "auto",
    near: float = 0.01,
    sh_degree: int = 3,
    colors: Tensor | None = None,
) -> RenderOutput:
    """Functional core of :func:`render` on activated tensors.

    Args:
        means: ``[N, 3]`` world centres (metres).
        quats: ``[N, 4]`` rotations ``[qx, qy, qz, qw]`` (need not be normalised).
        scales: ``[N, 3]`` standard deviations (metres).
        opacities: ``[N]`` in (0, 1).
        sh: ``[N, K, 3]`` SH coefficients, ``K >= (sh_degree + 1)^2``; ignored when ``colors`` is given.
        camera: intrinsics and image size.
        world_to_camera: ``[4, 4]`` T_cw (may require grad).
        background: ``[3]`` RGB, default black.
        backend: ``auto | torch | cpu | gsplat`` (see :func:`resolve_backend`).
        near: metres; Gaussians with camera z <= near are culled.
        sh_degree: 0..3.
        colors: optional ``[N, 3]`` view-independent colours replacing the SH colour.
    """
    n = means.shape[0]
    dtype, device = means.dtype, means.device
    if world_to_camera.shape != (4, 4):
        raise ValueError(f"render: world_to_camera must be [4, 4], got {list(world_to_camera.shape)}")
    if colors is None and sh is None:
        raise ValueError("render: give either sh [N, K, 3] or colors [N, 3]")
    if background is None:
        background = torch.zeros(3, dtype=dtype, device=device)
    background = torch.as_tensor(background, dtype=dtype, device=device)
    world_to_camera = world_to_camera.to(device=device, dtype=dtype)
    if not 0 <= int(sh_degree) <= 3:
        raise ValueError(f"render: sh_degree must be 0..3, got {sh_degree} (config key render.sh_degree)")
    if not near > 0:
        raise ValueError(f"render: near must be > 0 metres, got {near} (config key render.near)")
    used = resolve_backend(backend, device)
    if used == "cpu" and device.type != "cpu":
        raise ValueError(f"render backend 'cpu' needs CPU tensors, got device {device} (config key render.backend)")
    if n == 0:
        H, W = camera.height, camera.width
        color = background[:, None, None].expand(3, H, W).clone()
        zero = torch.zeros(H, W, dtype=dtype, device=device)
        radii = torch.zeros(0, dtype=torch.int32, device=device)
        return RenderOutput(color, zero, zero.clone(), radii, radii > 0, means[:, :2], zero.clone(), used)

    if used == "gsplat":
        return render_gsplat(
            means, quats, scales, opacities, sh, camera, world_to_camera, background, near, sh_degree, colors
        )

    proj = project_gaussians(means, quats, scales, opacities, world_to_camera, camera, near)
    if colors is None:
        colors = _visible_sh_colors(means, sh, proj.visible, world_to_camera, sh_degree)
    means2d = proj.means2d
    if means2d.requires_grad:
        means2d.retain_grad()
    color, depth_sum, alpha = rasterize(
        means2d, proj.conics, colors, opacities, proj.depths, proj.radii, camera.width, camera.height, background,
        backend=used,
    )
    return RenderOutput(
        color=color,
        depth=expected_depth(depth_sum, alpha),
        alpha=alpha,
        radii=proj.radii,
        visible=proj.visible,
        means2d=means2d,
        depth_sum=depth_sum,
        backend=used,
    )


def _visible_sh_colors(means: Tensor, sh: Tensor, visible: Tensor, world_to_camera: Tensor, sh_degree: int) -> Tensor:
    """``[N, 3]`` SH colours, evaluated only for visible Gaussians (the rasterizer ignores the others; zeros there).

    SH of degree 3 with its direction gradient costs about as much as the projection, and a SLAM view sees only
    part of the map, so culled Gaussians are skipped when there are any.
    """
    n_vis = int(visible.sum())
    if n_vis == visible.numel():
        idx = None
        m, k = means, sh
    else:
        idx = torch.nonzero(visible).squeeze(1)
        m, k = means[idx], sh[idx]
    dirs = m - camera_center(world_to_camera)
    dirs = dirs / dirs.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    col = sh_to_color(k, dirs, sh_degree)
    if idx is None:
        return col
    return torch.zeros(means.shape[0], 3, dtype=col.dtype, device=col.device).index_copy(0, idx, col)


def render(
    gaussians,
    camera: Intrinsics,
    world_to_camera: Tensor,
    background: Tensor | None = None,
    backend: str = "auto",
    near: float = 0.01,
    sh_degree: int = 3,
    *,
    colors: Tensor | None = None,
    detach_gaussians: bool = False,
) -> RenderOutput:
    """Render a :class:`dgslam.gaussians.GaussianMap` from world-to-camera pose ``world_to_camera``.

    Args:
        gaussians: the map (its activated means / rotations / scales / opacities / sh are used).
        camera: pinhole intrinsics; the output is ``camera.height x camera.width``.
        world_to_camera: ``[4, 4]`` T_cw (the inverse of the camera-to-world pose); may require grad. For pose
            optimisation pass ``se3_exp(xi) @ T_cw0`` (left perturbation, see the module docstring).
        background: ``[3]`` RGB behind the map (default black).
        backend: ``auto | torch | cpu | gsplat`` (``auto``: gsplat on CUDA, the C++ kernel on CPU, else torch).
        near: metres; Gaussians with camera z <= near are culled.
        sh_degree: SH degree used for colour (0..3).
        colors: optional ``[N, 3]`` colours replacing the SH colours (e.g. to render labels).
        detach_gaussians: render with the map's parameters detached (tracking: gradients only to the pose).

    Returns:
        :class:`RenderOutput` (colour ``[3, H, W]``, expected depth ``[H, W]``, accumulated opacity ``[H, W]``, ...),
        differentiable w.r.t. every Gaussian parameter (unless detached), ``world_to_camera``, ``colors`` and
        ``background``.

    Example::

        out = render(gmap, intr, se3.inverse(T_wc))
        loss = (out.color - rgb).abs().mean() + 0.1 * (out.depth - depth).abs().mean()
    """
    means, quats, scales, opacities, sh = (
        gaussians.means, gaussians.rotations, gaussians.scales, gaussians.opacities, gaussians.sh,
    )
    if detach_gaussians:
        means, quats, scales, opacities, sh = (t.detach() for t in (means, quats, scales, opacities, sh))
    return render_tensors(
        means, quats, scales, opacities, sh, camera, world_to_camera, background, backend, near, sh_degree, colors
    )


def render_from_config(
    gaussians, camera: Intrinsics, world_to_camera: Tensor, cfg: RenderConfig, **kwargs
) -> RenderOutput:
    """:func:`render` with ``backend``, ``near``, ``sh_degree`` and ``background`` from the ``render`` config section.

    Extra keyword arguments (``colors``, ``detach_gaussians``) are passed through.
    """
    bg = torch.tensor(cfg.background, dtype=gaussians.dtype, device=gaussians.device)
    if bg.shape != (3,):
        raise ValueError(f"config key render.background must be 3 numbers (RGB), got {cfg.background}")
    return render(
        gaussians, camera, world_to_camera, background=bg, backend=cfg.backend, near=cfg.near,
        sh_degree=cfg.sh_degree, **kwargs,
    )
