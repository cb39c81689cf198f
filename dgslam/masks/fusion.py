"""Fusion of the depth-warp and semantic masks (paper eq. 6) and the 1/8-resolution BA weights.

``M_j = (window-combined depth-warp mask) UNION M_sg``, then an optional square dilation.
All masks are ``[H, W]`` bool with True = dynamic.
"""
from __future__ import annotations

from typing import Literal, Optional

import torch
import torch.nn.functional as F

Tensor = torch.Tensor


def dilate(mask: Tensor, radius: int) -> Tensor:
    """Square dilation of ``mask [H, W]`` bool by ``radius`` pixels (a (2r+1)^2 window); r=0 -> copy."""
    if radius <= 0:
        return mask.clone()
    x = mask[None, None].float()
    return F.max_pool2d(x, 2 * radius + 1, stride=1, padding=radius)[0, 0] > 0.5


def dilate_reference(mask: Tensor, radius: int) -> Tensor:
    """Loop twin of :func:`dilate` for tests."""
    H, W = mask.shape
    out = torch.zeros_like(mask)
    for y in range(H):
        for x in range(W):
            y0, y1, x0, x1 = max(0, y - radius), min(H, y + radius + 1), max(0, x - radius), min(W, x + radius + 1)
            out[y, x] = bool(mask[y0:y1, x0:x1].any())
    return out


def fuse_masks(warp: Tensor, semantic: Optional[Tensor], dilation: int = 0) -> Tensor:
    """Paper eq. 6: ``warp | semantic``, dilated by ``dilation`` pixels. ``[H, W]`` bool each."""
    out = warp.clone() if semantic is None else (warp | semantic.to(torch.bool))
    return dilate(out, dilation)


def static_weight_at(mask: Tensor, factor: int = 8, reduce: Literal["mean", "min"] = "mean") -> Tensor:
    """Static weight of each ``factor x factor`` cell: the form the bundle adjustment consumes.

    Args:
        mask: ``[H, W]`` bool, True = dynamic (full resolution).
        factor: cell size in pixels (8 for DROID's 1/8-resolution flow).
        reduce: "mean": the fraction of static pixels in the cell, in [0, 1];
            "min": 1 only if every pixel of the cell is static, else 0.
    Returns:
        ``[ceil(H/factor), ceil(W/factor)]`` float in [0, 1]; a partial cell at the right or bottom
        border is judged on the pixels it has.
    """
    H, W = mask.shape
    static = (~mask.to(torch.bool)).float()[None, None]
    Hc, Wc = -(-H // factor), -(-W // factor)
    ph, pw = Hc * factor - H, Wc * factor - W
    if reduce == "mean":
        ones = torch.ones_like(static)
        s = F.avg_pool2d(F.pad(static, (0, pw, 0, ph)), factor) * factor * factor
        n = F.avg_pool2d(F.pad(ones, (0, pw, 0, ph)), factor) * factor * factor
        return (s / n)[0, 0]
    if reduce == "min":
        # pad with static (1) so that padding never makes a cell dynamic
        padded = F.pad(static, (0, pw, 0, ph), value=1.0)
        return -F.max_pool2d(-padded, factor)[0, 0]
    raise ValueError(f"masks.ba_reduce = {reduce!r}: expected 'mean' or 'min'")
