"""Depth re-timing: a depth image taken off the colour instant, moved there with the camera's velocity, matches the
depth a camera at the colour instant would have seen (ray-cast oracle on a tilted plane)."""
from __future__ import annotations

import numpy as np
import torch

from dgslam.geometry import se3
from dgslam.geometry.camera import Intrinsics
from dgslam.slam.retime import body_velocity, retime_depth

INTR = Intrinsics(80.0, 80.0, 39.5, 29.5, 80, 60)
N = np.array([0.2, -0.1, 1.0]) / np.linalg.norm([0.2, -0.1, 1.0])  # plane n . x = 2 (world)


def _raycast(T_wc: np.ndarray) -> torch.Tensor:
    v, u = np.mgrid[0:60, 0:80].astype(np.float64)
    rays = np.stack([(u - INTR.cx) / INTR.fx, (v - INTR.cy) / INTR.fy, np.ones_like(u)], -1)
    R, t = T_wc[:3, :3], T_wc[:3, 3]
    s = (2.0 - N @ t) / (rays @ (R.T @ N))
    return torch.as_tensor(s)  # z-depth (rays have z = 1)


def test_body_velocity_round_trip():
    xi = torch.tensor([0.3, -0.1, 0.2, 0.5, -0.8, 0.3], dtype=torch.float64)
    prev = se3.se3_exp(torch.tensor([0.1, 0.0, 0.0, 0.0, 0.2, 0.0], dtype=torch.float64))
    last = prev @ se3.se3_exp(xi * 0.033)
    torch.testing.assert_close(body_velocity(prev, last, 0.033), xi, rtol=1e-9, atol=1e-9)


def test_retimed_depth_matches_the_depth_at_the_colour_instant():
    vel = torch.tensor([0.2, 0.05, -0.1, 0.3, 0.9, -0.2], dtype=torch.float64)  # ~55 deg/s
    T_c = se3.se3_exp(torch.tensor([0.05, 0.02, 0.0, 0.02, -0.03, 0.01], dtype=torch.float64))
    dt = -0.03  # depth 30 ms before the colour
    T_d = T_c @ se3.se3_exp(vel * dt)
    d_depth, d_colour = _raycast(T_d.numpy()), _raycast(T_c.numpy())
    out = retime_depth(d_depth, INTR, vel, dt)
    inner = torch.zeros_like(out, dtype=torch.bool)
    inner[5:-5, 5:-5] = True
    ok = inner & (out > 0)
    assert float(ok.float().sum() / inner.sum()) > 0.9  # few splatting holes
    err_after = (out - d_colour)[ok].abs()
    err_before = (d_depth - d_colour)[ok].abs()
    # what is left is the nearest-pixel splatting (half a pixel of the plane's depth slope, ~2 mm here)
    assert float(err_after.median()) < 0.4 * float(err_before.median()), (err_after.median(), err_before.median())
    assert float(err_after.median()) < 3e-3
    assert float(err_before.median()) > 5e-3  # the test moves the camera enough to matter
    # no offset: unchanged
    assert torch.equal(retime_depth(d_depth, INTR, vel, 0.0), d_depth)
