"""Rolling-shutter rectification of a colour image by the camera's rotation (``data.readout_ms``).

A rolling shutter reads row ``r`` of an ``H``-row image at ``t + readout (r / (H - 1) - 1/2)``: the frame's timestamp
``t`` is its middle row's instant (the convention of the synthetic sensor, ``dgslam/data/synthetic/shutter.py``). At
fr1/rpy's 150-180 deg/s and a 25-30 ms readout, the first and last rows are seen from cameras about 4-5 degrees
apart, which no rigid camera model explains.

With the camera's body angular velocity ``omega`` (rad/s, from the last tracked poses at constant velocity) the
camera of row ``r`` is the middle camera turned by ``exp(omega dt_r)``. The rectified image is the one a global
shutter would have taken at ``t``: output pixel ``x`` has the middle-camera ray ``d = K^-1 x``, seen by the row-``r``
camera along ``exp(-omega dt_r) d``; its source row is found by fixed-point iteration (``r`` <- the row that ray
lands on, from ``r`` = the output row), and the colour is sampled bilinearly there. The translation over the readout
is left out: it needs depth and moves pixels far less than the rotation does on a hand-held camera (5 mm at 0.4 m/s
over 12 ms against 2 degrees at 180 deg/s). Pixels whose source lies outside the image keep their own colour.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

from dgslam.geometry.camera import Intrinsics

Tensor = torch.Tensor


def row_offsets(height: int, readout_s: float, dtype=torch.float64) -> Tensor:
    """``[height]`` seconds of each row's instant after the frame's (middle-row) timestamp."""
    if height < 2:
        return torch.zeros(height, dtype=dtype)
    return readout_s * (torch.arange(height, dtype=dtype) / (height - 1) - 0.5)


def source_pixels(intr: Intrinsics, omega: Tensor, readout_s: float, iters: int = 3) -> Tensor:
    """``[H, W, 2]`` (u, v) where the rolling-shutter image saw what a global shutter at the middle instant sees at
    each pixel (module docstring), for body angular velocity ``omega [3]`` rad/s.

    The row camera's rotation ``exp(-omega dt)`` turns about the fixed axis ``omega / |omega|``, so it is applied by
    Rodrigues' formula with a per-pixel angle, ``d + sin(a) k x d + (1 - cos(a)) k x (k x d)``: no matrix per pixel.
    """
    H, W = intr.height, intr.width
    dt = torch.float64
    v, u = torch.meshgrid(torch.arange(H, dtype=dt), torch.arange(W, dtype=dt), indexing="ij")
    d = torch.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, torch.ones_like(u)], -1)  # [H, W, 3]
    w = omega.to(dt)
    speed = float(w.norm())
    k = w / speed
    kd = torch.cross(k.expand_as(d), d, dim=-1)
    kkd = torch.cross(k.expand_as(d), kd, dim=-1)
    rows = v
    su, sv = u, v
    for _ in range(iters):
        a = -speed * readout_s * (rows / max(H - 1, 1) - 0.5)  # [H, W] radians: middle camera -> row camera
        x = d + torch.sin(a)[..., None] * kd + (1 - torch.cos(a))[..., None] * kkd
        z = x[..., 2].clamp_min(1e-9)
        su = intr.fx * x[..., 0] / z + intr.cx
        sv = intr.fy * x[..., 1] / z + intr.cy
        rows = sv.clamp(0, H - 1)
    return torch.stack([su, sv], -1)


def rectify(rgb: Tensor, intr: Intrinsics, omega: Tensor, readout_s: float) -> Tensor:
    """``rgb [3, H, W]`` from a rolling shutter -> the global-shutter image at its middle instant ``[3, H, W]``."""
    if readout_s == 0.0 or float(omega.abs().max()) == 0.0:
        return rgb
    H, W = rgb.shape[-2:]
    src = source_pixels(intr, omega, readout_s)
    inside = (src[..., 0] >= 0) & (src[..., 0] <= W - 1) & (src[..., 1] >= 0) & (src[..., 1] <= H - 1)
    grid = torch.stack([2 * src[..., 0] / max(W - 1, 1) - 1, 2 * src[..., 1] / max(H - 1, 1) - 1], -1)
    out = F.grid_sample(rgb[None].to(torch.float32), grid[None].to(torch.float32), mode="bilinear",
                        padding_mode="border", align_corners=True)[0].to(rgb.dtype)
    return torch.where(inside.to(rgb.device)[None], out, rgb)
