"""Fusion of the depth-warp and semantic masks (paper eq. (7)) and the 1/8-resolution BA weights.

``M_j = (window-combined depth-warp mask) UNION M_sg``, then an optional square dilation.
All masks are ``[H, W]`` bool with True = dynamic.
"""
from __future__ import annotations

from typing import Optional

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
    """Paper eq. (7): ``warp | semantic``, dilated by ``dilation`` pixels. ``[H, W]`` bool each."""
    out = warp.clone() if semantic is None else (warp | semantic.to(torch.bool))
    return dilate(out, dilation)
