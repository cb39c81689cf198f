"""Pose recovery through the renderer: perturb by 5 cm / 3 degrees, optimise the left twist with Adam, recover it.

Uses the fastest available CPU backend (``auto``: the C++ kernel when it builds, else torch).
"""
from __future__ import annotations

import math

import torch

from dgslam.gaussians import GaussianMap
from dgslam.geometry import se3
from dgslam.geometry.camera import Intrinsics
from dgslam.render import render

torch.set_num_threads(2)


def textured_room(spacing: float = 0.1, seed: int = 0) -> GaussianMap:
    """Gaussians on textured planes 0.9-3.2 m from the camera: back wall, floor, left wall, a panel, two cards.

    Depth variety matters: with only a far wall, sideways translation and rotation are nearly ambiguous.
    """
    g = torch.Generator().manual_seed(seed)
    pts, cols = [], []

    def plane(origin, du, dv, lu, lv):
        nu, nv = int(lu / spacing) + 1, int(lv / spacing) + 1
        i, j = torch.meshgrid(torch.arange(nu), torch.arange(nv), indexing="ij")
        du, dv = torch.tensor(du), torch.tensor(dv)
        p = torch.tensor(origin) + i.reshape(-1, 1) * spacing * du + j.reshape(-1, 1) * spacing * dv
        smooth = torch.stack(
            [
                0.5 + 0.35 * torch.sin(p[:, 0] * 5 + p[:, 1] * 2 + 1),
                0.5 + 0.35 * torch.sin(p[:, 1] * 4 - p[:, 2] * 3),
                0.5 + 0.35 * torch.cos(p[:, 2] * 5 + p[:, 0] * 3),
            ],
            1,
        )
        pts.append(p)
        cols.append((smooth + 0.1 * (torch.rand(p.shape[0], 3, generator=g) - 0.5)).clamp(0.02, 0.98))

    plane([-2.0, -1.5, 3.2], [1.0, 0, 0], [0, 1.0, 0], 4.0, 2.6)  # back wall
    plane([-2.0, 1.1, 0.5], [1.0, 0, 0], [0, 0, 1.0], 4.0, 2.7)  # floor
    plane([-1.3, -1.5, 0.5], [0.0, 0, 1.0], [0, 1.0, 0], 2.7, 2.6)  # left wall
    plane([0.3, -0.3, 1.4], [1.0, 0, 0.3], [0, 1.0, 0], 0.8, 1.4)  # panel
    plane([-0.5, 0.2, 0.9], [1.0, 0, -0.2], [0, 1.0, 0], 0.35, 0.35)  # near cards
    plane([0.1, -0.6, 1.0], [1.0, 0, 0.5], [0, 0.9, 0.3], 0.3, 0.3)
    return GaussianMap.from_points(torch.cat(pts), torch.cat(cols), scale=0.7 * spacing, opacity=0.95)


def test_pose_recovery_5cm_3deg():
    gm = textured_room()
    cam = Intrinsics(52.0, 52.0, 31.5, 23.5, 64, 48)
    T_wc = se3.make_pose(se3.so3_exp(torch.tensor([0.05, -0.1, 0.02])), torch.tensor([0.1, -0.05, 0.0]))
    T_ref = se3.inverse(T_wc)
    with torch.no_grad():
        ref = render(gm, cam, T_ref)
    assert (ref.alpha > 0.5).float().mean() > 0.95  # the scene fills the view
    axis = torch.nn.functional.normalize(torch.tensor([0.3, -1.0, 0.5]), dim=0)
    t_dir = torch.nn.functional.normalize(torch.tensor([1.0, 0.4, -0.7]), dim=0)
    T0 = se3.make_pose(se3.so3_exp(math.radians(3.0) * axis), 0.05 * t_dir) @ T_ref  # 5 cm, 3 degrees, on the left

    def error(xi):
        E = (se3.se3_exp(xi.detach().double()) @ T0.double()) @ se3.inverse(T_ref.double())
        return float(E[:3, 3].norm()), math.degrees(float(se3.so3_log(E[:3, :3]).norm()))

    t_err0, r_err0 = error(torch.zeros(6))
    assert abs(t_err0 - 0.05) < 1e-6 and abs(r_err0 - 3.0) < 1e-4
    mask = ref.alpha > 0.9  # depth term only where the reference is solid (expected depth is ill-defined at edges)
    xi = torch.zeros(6, requires_grad=True)
    iters = 120
    opt = torch.optim.Adam([xi], lr=1e-2)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda i: 1.0 if i < iters // 2 else 0.01 ** ((i - iters // 2) / (iters - iters // 2)))
    for _ in range(iters):
        opt.zero_grad()
        out = render(gm, cam, se3.se3_exp(xi) @ T0, detach_gaussians=True)
        loss = (out.color - ref.color).pow(2).mean() + (out.depth - ref.depth)[mask].pow(2).mean()
        loss.backward()
        opt.step()
        sched.step()
    t_err, r_err = error(xi)
    assert t_err < 1e-3 and r_err < 0.1, (t_err, r_err)
