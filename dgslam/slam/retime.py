"""Depth re-timing: move a depth image to its colour image's instant (``data.retime_depth``).

A Kinect's depth and colour frames are not taken together: on TUM fr1 the associated depth is up to 20 ms off the
colour (fr1/rpy frames 400-599: median -13 ms), which at the sequence's 50 deg/s is 0.6 deg of misregistration
between the two images of one frame. With the camera's velocity ``xi`` (a body twist per second, from the last two
tracked poses: constant velocity), the depth camera at ``t_d`` and the colour camera at ``t_c`` are related by
``T_c^-1 T_d = exp(xi (t_d - t_c))``; every depth point is carried into the colour camera and forward-splatted to
its nearest pixel, the nearest surface winning (z-buffer). Pixels nothing lands on stay invalid (0).
"""
from __future__ import annotations

import torch

from dgslam.geometry import se3
from dgslam.geometry.camera import Intrinsics
from dgslam.masks.depth_warp import warp_pixels

Tensor = torch.Tensor


def body_velocity(prev_c2w: Tensor, last_c2w: Tensor, dt: float) -> Tensor:
    """``[6]`` body twist per second ``log(prev^-1 last) / dt`` of two camera-to-world poses ``dt`` seconds apart."""
    return se3.se3_log(se3.inverse(prev_c2w.to(torch.float64)) @ last_c2w.to(torch.float64)) / dt


def warp_depth(depth: Tensor, intr: Intrinsics, T_target_from_source: Tensor) -> Tensor:
    """Forward-warp ``depth [H, W]`` (metres, 0 invalid) by a rigid motion of its camera -> ``[H, W]`` (z-buffered)."""
    H, W = depth.shape
    T = T_target_from_source.to(depth.device, torch.float64)
    uv, z = warp_pixels(depth.to(torch.float64), T[None], intr)
    uv, z = uv.reshape(-1, 2), z.reshape(-1)
    u = torch.round(uv[:, 0]).long()
    v = torch.round(uv[:, 1]).long()
    ok = (depth.reshape(-1) > 0) & (z > 0) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
    out = torch.full((H * W,), float("inf"), dtype=torch.float64, device=depth.device)
    out.scatter_reduce_(0, (v * W + u)[ok], z[ok], reduce="amin")
    out = torch.where(torch.isfinite(out), out, torch.zeros_like(out))
    return out.reshape(H, W).to(depth.dtype)


def retime_depth(depth: Tensor, intr: Intrinsics, velocity: Tensor, dt: float) -> Tensor:
    """``depth [H, W]`` taken ``dt = t_depth - t_colour`` seconds off the colour image, moved to the colour instant
    with the body ``velocity [6]`` (per second) -> ``[H, W]``."""
    if dt == 0.0:
        return depth
    return warp_depth(depth, intr, se3.se3_exp(velocity.to(torch.float64) * dt))
