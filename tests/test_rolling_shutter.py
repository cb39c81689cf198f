"""Rolling-shutter rectification (dgslam/geometry/rolling_shutter.py) against an exact ray caster with row times.

A textured box room is ray-cast twice from a camera turning at a known rate: once with every row at the frame's
instant (a global shutter), once with row ``r`` at its own instant (the synthetic sensor's convention,
dgslam/data/synthetic/shutter.py). The rectified rolling image must land where the global one is; the rolling image
as it is (a rigid camera model) does not. The generator's own row offsets are the ones modelled.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from dgslam.data.synthetic.shutter import row_offsets as generator_row_offsets
from dgslam.geometry.camera import Intrinsics
from dgslam.geometry.rolling_shutter import rectify, row_offsets
from dgslam.geometry.se3 import se3_exp

INTR = Intrinsics(fx=260.0, fy=260.0, cx=159.5, cy=119.5, width=320, height=240)
LO = torch.tensor([-1.7, -1.2, -0.9], dtype=torch.float64)
HI = torch.tensor([2.1, 1.4, 3.2], dtype=torch.float64)


def cast(poses_of_rows: torch.Tensor) -> torch.Tensor:
    """``[3, H, W]`` colour of the room's walls (a smooth texture of the hit point), row ``v`` seen from
    ``poses_of_rows[v]`` (camera-to-world)."""
    H, W = INTR.height, INTR.width
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
    rc = torch.stack([(u - INTR.cx) / INTR.fx, (v - INTR.cy) / INTR.fy, torch.ones_like(u)], -1)
    R, t = poses_of_rows[:, :3, :3], poses_of_rows[:, :3, 3]  # [H, 3, 3], [H, 3]
    rw = torch.einsum("hij,hwj->hwi", R, rc)
    o = t[:, None, :].expand(H, W, 3)
    lam = torch.full((H, W), math.inf, dtype=torch.float64)
    for axis in range(3):
        for bound in (LO[axis], HI[axis]):
            d = rw[..., axis]
            hit = (bound - o[..., axis]) / torch.where(d.abs() > 1e-12, d, torch.full_like(d, 1e-12))
            lam = torch.where((hit > 0) & (hit < lam), hit, lam)
    X = o + lam[..., None] * rw
    return torch.stack([0.5 + 0.4 * torch.sin(5 * X[..., 0] + 3 * X[..., 2]), 0.5 + 0.4 * torch.sin(4 * X[..., 1] - 2 * X[..., 2]),
                        0.5 + 0.4 * torch.cos(3 * X[..., 0] + 4 * X[..., 1])]).to(torch.float32)


def test_row_offsets_are_the_generators():
    np.testing.assert_allclose(row_offsets(240, 0.025).numpy(), generator_row_offsets(240, 0.025), atol=1e-12)


def test_rectified_rows_land_where_the_ray_caster_put_them():
    omega = torch.tensor([0.4, math.radians(170.0), -0.3], dtype=torch.float64)  # rad/s, body frame: a fast yaw
    readout = 0.027
    mid = se3_exp(torch.tensor([0.1, -0.05, 0.3, 0.02, 0.3, -0.01], dtype=torch.float64))
    dts = row_offsets(INTR.height, readout)
    rows = torch.stack([mid @ se3_exp(torch.cat([torch.zeros(3, dtype=torch.float64), omega * dt])) for dt in dts])
    rolling = cast(rows)
    glob = cast(mid[None].expand(INTR.height, 4, 4))
    fixed = rectify(rolling, INTR, omega, readout)
    inner = (slice(None), slice(20, -20), slice(30, -30))  # sources inside the image
    err_rigid = float((rolling - glob)[inner].abs().mean())
    err_fixed = float((fixed - glob)[inner].abs().mean())
    assert err_fixed < 0.1 * err_rigid, (err_fixed, err_rigid)
    assert err_fixed < 0.01
    # no rotation or no readout: the image is returned as it is
    assert rectify(rolling, INTR, torch.zeros(3, dtype=torch.float64), readout) is rolling
    assert rectify(rolling, INTR, omega, 0.0) is rolling
