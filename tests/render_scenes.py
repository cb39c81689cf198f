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
