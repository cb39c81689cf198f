"""The record mapping and fine tracking work on: one keyframe at the map resolution."""
from __future__ import annotations

from dataclasses import dataclass, replace

import torch
import torch.nn.functional as F

from dgslam.geometry.camera import Intrinsics

Tensor = torch.Tensor


@dataclass
class MapKeyframe:
    """One keyframe at the map resolution ``h x w``.

    frame_index: index of the frame in the sequence; rgb ``[3, h, w]`` in [0, 1]; depth ``[h, w]`` metres (0 invalid);
    static ``[h, w]`` bool (True = static in the motion mask); pose_c2w ``[4, 4]`` float64 camera-to-world, the pose
    the map was optimised with (kept in sync with the front end while the keyframe is in its window); exposure: the
    starting ``(a, b)`` of its affine brightness ``exp(a) C + b`` (fine tracking's estimate; ``mapping.exposure``).
    """

    frame_index: int
    rgb: Tensor
    depth: Tensor
    static: Tensor
    pose_c2w: Tensor
    exposure: tuple[float, float] = (0.0, 0.0)


def apply_exposure(color: Tensor, exposure: Tensor | None) -> Tensor:
    """``color [3, h, w]`` (a render of the map) seen with the affine brightness ``exposure [2] = (a, b)``:
    ``exp(a) color + b`` (None = unchanged). Differentiable in both."""
    if exposure is None:
        return color
    return torch.exp(exposure[0]) * color + exposure[1]


def downscale_intrinsics(intr: Intrinsics, factor: int) -> Intrinsics:
    """Intrinsics of an image shrunk by an integer ``factor`` (block averaging; pixel-centre convention)."""
    if factor == 1:
        return intr
    w, h = intr.width // factor, intr.height // factor
    # crop right/bottom to a multiple of factor (cx, cy unchanged), then shrink
    return replace(intr, width=w * factor, height=h * factor).scaled(w, h)


def downscale_images(rgb: Tensor, depth: Tensor, static: Tensor, factor: int) -> tuple[Tensor, Tensor, Tensor]:
    """Shrink ``rgb [3, H, W]``, ``depth [H, W]``, ``static [H, W]`` by an integer ``factor``.

    Colour: block mean. Depth: median of the block's valid readings (a real reading, never a mix of a foreground
    and a background surface; 0 where the block has none). Static: True only where the whole block is static.
    Images are cropped to a multiple of ``factor`` first (matching :func:`downscale_intrinsics`).
    """
    if factor == 1:
        return rgb, depth, static
    h, w = depth.shape[0] // factor, depth.shape[1] // factor
    rgb_s = F.avg_pool2d(rgb[:, : h * factor, : w * factor][None], factor)[0]
    return rgb_s, downscale_depth(depth, factor), downscale_static(static, factor)


def downscale_depth(depth: Tensor, factor: int) -> Tensor:
    """Shrink ``depth [H, W]`` (metres, 0 invalid) by an integer ``factor``: the median of each block's valid readings,
    0 where it has none (cropped to a multiple of ``factor`` first, as :func:`downscale_images`)."""
    if factor == 1:
        return depth
    h, w = depth.shape[0] // factor, depth.shape[1] // factor
    depth = depth[: h * factor, : w * factor]
    blocks = depth.reshape(h, factor, w, factor).permute(0, 2, 1, 3).reshape(h, w, factor * factor)
    blocks = torch.where(blocks > 0, blocks, torch.full_like(blocks, float("nan")))
    return torch.nan_to_num(torch.nanmedian(blocks, dim=-1).values, nan=0.0)


def downscale_static(static: Tensor, factor: int) -> Tensor:
    """Shrink a static mask ``[H, W]`` bool by an integer ``factor``: True only where the whole block is static (cropped
    to a multiple of ``factor`` first, as :func:`downscale_images`)."""
    if factor == 1:
        return static
    h, w = static.shape[0] // factor, static.shape[1] // factor
    static = static[: h * factor, : w * factor]
    return (-F.max_pool2d(-(static.float())[None, None], factor))[0, 0] > 0.5
