"""Seeded random Gaussian scenes for the render tests (shared by the facade / oracle tests)."""
from __future__ import annotations

import math

import torch

from dgslam.geometry import se3
from dgslam.geometry.camera import Intrinsics


def random_scene(n: int, width: int, height: int, seed: int, dtype=torch.float64, kinds: str = "mixed", sh_scale=0.3):
    """Raw-ish scene: dict(means, quats (xyzw), scales, opacities, sh [N,16,3]), camera, T_cw, background.

    ``kinds="mixed"`` includes Gaussians behind the camera, off-screen, huge, tiny and nearly transparent.
    """
    g = torch.Generator().manual_seed(seed)
    rnd = lambda *s: torch.rand(*s, generator=g, dtype=dtype)  # noqa: E731
    rndn = lambda *s: torch.randn(*s, generator=g, dtype=dtype)  # noqa: E731
    f = 0.9 * width * (1 + 0.3 * float(rnd(1)))
    cam = Intrinsics(fx=f, fy=f * (0.9 + 0.2 * float(rnd(1))), cx=(width - 1) / 2 + 2 * float(rnd(1)), cy=(height - 1) / 2 - 1.5 * float(rnd(1)), width=width, height=height)
    # Points in camera frame inside the view frustum, depth 1.5 .. 4.5
    z = 1.5 + 3 * rnd(n)
    x = (rnd(n) * 2 - 1) * 0.6 * width / cam.fx * z
    y = (rnd(n) * 2 - 1) * 0.6 * height / cam.fy * z
    pc = torch.stack([x, y, z], -1)
    log_s = math.log(0.04) + 0.6 * rndn(n, 3)
    op = 0.05 + 0.9 * rnd(n)
    if kinds == "mixed" and n >= 8:
        k = n // 8
        pc[:k, 2] = -0.5 - rnd(k)  # behind the camera
        pc[k : 2 * k, 0] = pc[k : 2 * k, 2] * (1.2 + rnd(k)) * width / cam.fx  # off-screen to the right
        log_s[2 * k : 2 * k + 2] = math.log(0.8)  # huge
        log_s[2 * k + 2 : 3 * k] = math.log(0.002)  # tiny
        op[3 * k : 4 * k] = 0.004 + 0.01 * rnd(k)  # nearly transparent (some below 1/255: culled)
        # just outside the frustum but large enough to reach into the image: exercises the EWA clamp
        side = torch.where(rnd(k) < 0.5, -1.0, 1.0).to(dtype)
        pc[4 * k : 5 * k, 0] = side * (0.7 + 0.3 * rnd(k)) * width / cam.fx * pc[4 * k : 5 * k, 2]
        log_s[4 * k : 5 * k] = math.log(0.15) + 0.3 * rndn(k, 3)
        # just in front of the near plane (parts of them behind the camera): huge footprints
        pc[5 * k : 5 * k + 1, 2] = 0.05 + 0.2 * rnd(1)
        log_s[5 * k : 5 * k + 1] = math.log(0.05)
    # A random camera pose: T_wc with modest rotation, map means into the world.
    xi = torch.cat([rndn(3) * 0.3, rndn(3) * 0.2])
    T_wc = se3.se3_exp(xi)
    means = se3.transform_points(T_wc, pc)
    T_cw = se3.inverse(T_wc)
    quats = rndn(n, 4)
    quats = quats / quats.norm(dim=-1, keepdim=True)
    sh = rndn(n, 16, 3) * sh_scale
    sh[:, 0, :] = (rnd(n, 3) - 0.5) / 0.28209479177387814
    bg = rnd(3)
    return dict(means=means, quats=quats, scales=torch.exp(log_s), opacities=op, sh=sh), cam, T_cw, bg


def textured_wall_scene(seed: int = 0, texture_scale: float = 1.0, jitter: float = 0.01):
    """A textured wall around z = 2 m plus a box in front, dense enough to be opaque.

    ``texture_scale`` multiplies the texture's spatial frequencies; ``jitter``: metres of depth noise of the centres.
    """
    g = torch.Generator().manual_seed(seed)
    ys, xs = torch.meshgrid(torch.linspace(-1.2, 1.2, 60), torch.linspace(-1.6, 1.6, 80), indexing="ij")
    wall = torch.stack([xs.reshape(-1), ys.reshape(-1), torch.full((xs.numel(),), 2.0)], 1)
    bx, by = torch.meshgrid(torch.linspace(-0.3, 0.3, 16), torch.linspace(-0.3, 0.3, 16), indexing="ij")
    box = torch.stack([bx.reshape(-1) - 0.4, by.reshape(-1), torch.full((bx.numel(),), 1.4)], 1)
    pts = torch.cat([wall, box])
    # depth jitter (like back-projected sensor depth): on an exactly fronto-parallel plane of overlapping Gaussians a
    # rotation reorders them en masse, which no gradient sees; jitter makes the order stable under small motions
    pts[:, 2] += jitter * torch.randn(pts.shape[0], generator=g)
    # smooth texture (wavelengths of 15-40 cm): a well-posed alignment problem at this resolution
    ph = torch.rand(3, generator=g) * 6.28
    k = texture_scale
    rgb = torch.stack([0.5 + 0.4 * torch.sin(pts[:, 0] * 25 * k + ph[0]) * torch.cos(pts[:, 1] * 16 * k),
                       0.5 + 0.4 * torch.sin(pts[:, 1] * 30 * k + ph[1]),
                       0.5 + 0.4 * torch.cos((pts[:, 0] + pts[:, 1]) * 20 * k + ph[2])], 1)
    from dgslam.gaussians.map import GaussianMap

    return GaussianMap.from_points(pts, rgb, scale=0.035, opacity=0.95)
