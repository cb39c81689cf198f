"""Which pixels to trust in mapping: training-free per-pixel weights beside the motion mask.

Two weights multiply the colour and depth L1 terms of paper eq. (12) (the motion mask still zeroes dynamic pixels):

* **blur** (:func:`blur_weights`): one weight per keyframe from its sharpness (mean squared grey-level gradient)
  against the window's median, ``min(1, s_k / median(s)) ** mapping.trust_blur_power``: a frame blurred by fast motion
  pulls less on the map's texture than its sharp neighbours.
* **residual consistency** (:func:`consistency_weights`): a pixel whose render residual is much larger than the
  residuals of the same surface point in the other keyframes of the window (the point re-projected with its depth,
  depth-checked, looked up there as the largest residual of its 3 x 3 neighbourhood) is something only this view saw: an unmasked mover, a specular highlight, a
  blur streak. Its weight is ``1 / (1 + (excess / mapping.trust_sigma)^2)`` (Cauchy) with
  ``excess = max(0, r_k - median_j r_j)``. A region the map fits badly in every view keeps weight 1 (it must be
  learned, not ignored), and so does a pixel no other keyframe sees. This is the uncertainty that WildGS-SLAM and
  DROID-W learn with a network, computed here from the window itself.
"""
from __future__ import annotations

from typing import Sequence

import torch
import torch.nn.functional as F

from dgslam.geometry.camera import Intrinsics
from dgslam.masks.depth_warp import relative_pose, warp_pixels

Tensor = torch.Tensor


def sharpness(rgb: Tensor) -> float:
    """Mean squared grey-level gradient of ``rgb [3, H, W]`` (forward differences)."""
    g = rgb.mean(0)
    gx = g[:, 1:] - g[:, :-1]
    gy = g[1:, :] - g[:-1, :]
    return float((gx * gx).mean() + (gy * gy).mean())


def blur_weights(rgbs: Sequence[Tensor], power: float) -> list[float]:
    """One weight per image ``[3, H, W]``: ``min(1, s_k / median(s)) ** power`` (``power`` 0 = all 1)."""
    s = torch.tensor([sharpness(x) for x in rgbs], dtype=torch.float64)
    if power == 0 or len(s) == 0:
        return [1.0] * len(rgbs)
    med = float(s.median()) if len(s) > 1 else float(s[0])
    if med <= 0:
        return [1.0] * len(rgbs)
    return [float(min(1.0, float(v) / med) ** power) for v in s]


def consistency_weights(residuals: Sequence[Tensor], depths: Sequence[Tensor], poses_c2w: Sequence[Tensor],
                        intr: Intrinsics, sigma: float, depth_tolerance: float) -> list[Tensor]:
    """Per-pixel weights ``[H, W]`` of each keyframe of a window (see the module docstring).

    Args:
        residuals: per keyframe ``[H, W]`` render residual (mean absolute colour error over the channels; NaN or
            negative = unknown, e.g. dynamic or unrendered pixels).
        depths: per keyframe ``[H, W]`` sensor depth (metres, 0 = none); poses_c2w: ``[4, 4]`` camera-to-world each.
        intr: the keyframes' intrinsics. sigma: residual excess (intensity) at which the weight halves.
        depth_tolerance: metres; a re-projected point counts as seen in another keyframe when its depth there agrees
            with that keyframe's sensor depth within this.
    """
    K = len(residuals)
    if K < 2:  # no other view: no evidence against any pixel
        return [torch.ones_like(r) for r in residuals]
    # each view's residual as the largest within its 3 x 3 neighbourhood: a point re-projected next to a residual edge
    # (rounding, small pose errors) is compared with the high side, so only a clear excess counts
    looked_up = [F.max_pool2d(torch.nan_to_num(r, nan=-1.0)[None, None], 3, 1, 1)[0, 0] for r in residuals]
    out = []
    for k in range(K):
        r_k = residuals[k]
        H, W = r_k.shape
        others = []
        js = [j for j in range(K) if j != k]
        dt = depths[k].dtype
        T_jk = relative_pose(poses_c2w[k].to(dt), torch.stack([poses_c2w[j].to(dt) for j in js]))
        uvs, zs = warp_pixels(depths[k], T_jk, intr)  # every other keyframe at once
        for n, j in enumerate(js):
            uv, z = uvs[n].reshape(-1, 2), zs[n].reshape(-1)
            u = torch.round(uv[:, 0]).long()
            v = torch.round(uv[:, 1]).long()
            inside = (z > 0) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
            uc, vc = u.clamp(0, W - 1), v.clamp(0, H - 1)
            dj = depths[j][vc, uc]
            rj = looked_up[j][vc, uc]
            ok = inside & (depths[k].reshape(-1) > 0) & (dj > 0) & ((z - dj).abs() < depth_tolerance) & (rj >= 0)
            others.append(torch.where(ok, rj, torch.full_like(rj, float("nan"))))
        ref = torch.nanmedian(torch.stack(others, 0), dim=0).values.reshape(H, W)
        excess = (r_k - ref).clamp_min(0.0)
        w = 1.0 / (1.0 + (excess / sigma) ** 2)
        w = torch.where(torch.isfinite(w) & (r_k >= 0), w, torch.ones_like(w))  # no evidence elsewhere: trusted
        out.append(w)
    return out


def colour_residual(render: Tensor, target: Tensor, static: Tensor) -> Tensor:
    """``[H, W]`` mean absolute colour error of ``render``/``target [3, H, W]``; NaN where ``static`` is False."""
    r = (render - target).abs().mean(0)
    return torch.where(static, r, torch.full_like(r, float("nan")))


def smooth_weights(w: Tensor, radius: int) -> Tensor:
    """A min-filter of ``w [H, W]`` over ``(2 radius + 1)^2`` pixels (a distrusted pixel's neighbours follow it)."""
    if radius <= 0:
        return w
    return -F.max_pool2d(-w[None, None], 2 * radius + 1, 1, radius)[0, 0]
