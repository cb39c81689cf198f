"""The 1/8 grid of the front end: masks, depths and flow magnitudes moved between full resolution and cells.

Grid convention (written once in :mod:`dgslam.frontend.operators.base`): frames are H x W (multiples of 8), the grid
has h = H/8 by w = W/8 cells, cell k centred on full-resolution coordinate 8k + 3.5.
"""
from __future__ import annotations

from typing import Optional

import numpy as np
import torch
import torch.nn.functional as F

from dgslam.data.frame import Frame
from dgslam.frontend.config import FrontendConfig

Tensor = torch.Tensor
F64 = torch.float64


def mask_to_cells(static: Tensor, min_static: float, erode_cells: int) -> Tensor:
    """Full-res static mask ``[H, W]`` (1 static, 0 dynamic; float or bool) -> ``[H/8, W/8]`` cell weights.

    A cell's weight is its static fraction, set to 0 below ``min_static``; ``erode_cells`` > 0 then
    takes the minimum over a (2e+1)^2 neighbourhood of cells (dynamic regions grow by e cells: flow
    near a moving object's boundary is unreliable).
    """
    m = static.to(torch.float32)[None, None]
    frac = F.avg_pool2d(m, 8)
    frac = torch.where(frac >= min_static, frac, torch.zeros_like(frac))
    if erode_cells > 0:
        k = 2 * erode_cells + 1
        frac = -F.max_pool2d(-frac, k, stride=1, padding=erode_cells)
    return frac[0, 0]


def depth_to_cell_disparity(
    depth: Tensor, min_valid_frac: float, max_spread: float, min_depth: float
) -> tuple[Tensor, Tensor]:
    """Sensor depth ``[H, W]`` (metres, 0 invalid) -> (prior, init) inverse depths ``[H/8, W/8]`` (1/m, 0 = none).

    ``init``: the mean inverse depth of a cell's valid pixels when at least ``min_valid_frac`` of
    them are valid (the BA's starting value). ``prior``: the same, only where the pixels' inverse
    depths also spread (max - min) by at most ``max_spread`` times the mean (cells across a depth
    edge or on a steep surface get no prior).
    """
    valid = (depth > min_depth).to(torch.float32)
    inv = torch.where(depth > min_depth, 1.0 / depth.clamp_min(min_depth), torch.zeros_like(depth)).to(torch.float32)
    cnt = F.avg_pool2d(valid[None, None], 8)[0, 0]
    s = F.avg_pool2d(inv[None, None], 8)[0, 0]
    mean = s / cnt.clamp_min(1e-6)
    hi = F.max_pool2d(inv[None, None], 8)[0, 0]
    lo = -F.max_pool2d(torch.where(valid > 0, -inv, torch.full_like(inv, -1e6))[None, None], 8)[0, 0]
    has = cnt >= min_valid_frac
    ok = has & ((hi - lo) <= max_spread * mean)
    zero = torch.zeros_like(mean)
    return torch.where(ok, mean, zero), torch.where(has, mean, zero)


def sample_cells(grid_values: Tensor, coords: Tensor) -> Tensor:
    """Bilinear sample of ``grid_values [E, h, w]`` at grid pixel ``coords [E, h, w, 2]`` (0 outside)."""
    E, h, w = grid_values.shape
    gx = 2 * coords[..., 0] / max(w - 1, 1) - 1
    gy = 2 * coords[..., 1] / max(h - 1, 1) - 1
    g = torch.stack([gx, gy], -1).to(grid_values.dtype)
    return F.grid_sample(grid_values[:, None], g, mode="bilinear", padding_mode="zeros", align_corners=True)[:, 0]


def masked_weight(
    weight: Tensor,
    cell_mask: Tensor,
    ii: Tensor,
    jj: Optional[Tensor] = None,
    coords: Optional[Tensor] = None,
) -> Tensor:
    """Sigma_ij * M (the weight of paper eq. (8)): weight ``[E, h, w, 2]`` times the static mask of the SOURCE cells.

    The residual of edge (i -> j) lives on the cells of frame i, so frame i's mask ``M_i`` (cell
    weights ``cell_mask [N, h, w]``, 1 static) zeroes the residuals of pixels on moving objects.
    With ``jj`` and ``coords`` (the current induced correspondences, grid pixels) the mask of the
    target frame j is also sampled where the cell lands: a static point hidden behind a moving
    object in frame j has no valid correspondence either.
    """
    m = cell_mask[ii].to(weight.dtype)
    if jj is not None and coords is not None:
        m = m * sample_cells(cell_mask[jj].to(weight.dtype), coords)
    return weight * m[..., None]


def cell_weighted_mean(mag: Tensor, weight: Optional[Tensor]) -> float:
    """Mean of ``mag [h * k, w * k]`` (per-pixel flow magnitudes at ``k`` pixels per 1/8-grid cell, ``k >= 1``)
    weighted by ``weight [h, w]`` (cell weights >= 0; each cell's weight spread over its k x k pixels); ``None`` or
    an all-zero weight = the plain mean."""
    mag = mag.to(torch.float64)
    if weight is None:
        return float(mag.mean())
    w = weight.to(device=mag.device, dtype=torch.float64)
    kh, kw = mag.shape[0] // w.shape[0], mag.shape[1] // w.shape[1]
    if kh < 1 or kw < 1 or kh * w.shape[0] != mag.shape[0] or kw * w.shape[1] != mag.shape[1]:
        raise ValueError(f"cell_weighted_mean: flow {tuple(mag.shape)} is not a whole multiple of the cell grid "
                         f"{tuple(w.shape)}")
    cell_mag = F.avg_pool2d(mag[None, None], (kh, kw))[0, 0]  # [h, w] the mean magnitude of each cell's pixels
    total = float(w.sum())
    if total <= 0:
        return float(mag.mean())
    return float((cell_mag * w).sum() / total)


class CellGrid:
    """The front end's working frame (``H x W``, the frames' sides cut down to multiples of 8, right/bottom) and its
    ``h x w`` grid: what the front end takes from a frame and a mask."""

    def __init__(self, H: int, W: int, cfg: FrontendConfig, device: torch.device):
        self.H, self.W, self.h, self.w = H, W, H // 8, W // 8
        self.cfg, self.device = cfg, device

    def tensors(self, frame: Frame) -> tuple[Tensor, Tensor]:
        """The frame's image [3, H, W] float32 in [0, 1] and depth [H, W] float32 metres on the device."""
        rgb, depth = np.asarray(frame.rgb), np.asarray(frame.depth)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or depth.shape != rgb.shape[:2]:
            raise ValueError(f"frontend: frame {frame.index}: rgb {rgb.shape} / depth {depth.shape} not [H, W, 3] / [H, W]")
        if rgb.shape[0] < self.H or rgb.shape[1] < self.W:
            raise ValueError(f"frontend: frame {frame.index} is {rgb.shape[1]}x{rgb.shape[0]}, expected {self.W}x{self.H}")
        image = torch.from_numpy(np.ascontiguousarray(rgb[: self.H, : self.W])).to(self.device, torch.float32)
        image = image.permute(2, 0, 1).contiguous()
        d = torch.from_numpy(np.ascontiguousarray(depth[: self.H, : self.W])).to(self.device, torch.float32)
        return image, d

    def static_cells(self, mask: Optional[Tensor], idx: int) -> Tensor:
        """[h, w] float64 static cell weights of frame ``idx``'s [H, W] static mask (1 static; None = all static)."""
        if mask is None:
            return torch.ones(self.h, self.w, dtype=F64, device=self.device)
        m = torch.as_tensor(mask, device=self.device)
        if m.shape[0] < self.H or m.shape[1] < self.W or m.ndim != 2:
            raise ValueError(f"frontend: static mask of frame {idx} has shape {tuple(m.shape)}, expected [{self.H}, {self.W}]")
        return mask_to_cells(m[: self.H, : self.W], self.cfg.mask_min_static, self.cfg.mask_erode_cells).to(F64)

    def inputs(self, frame: Frame, static: Optional[Tensor]) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        """The frame's image [3, H, W], depth [H, W], static cells [h, w] (``static [H, W]``, 1 static; None = all)
        and (prior, init) inverse-depth cells [h, w]."""
        image, depth = self.tensors(frame)
        cells = self.static_cells(static, int(frame.index))
        return (image, depth, cells, *self.disparity(depth))

    def disparity(self, depth: Tensor) -> tuple[Tensor, Tensor]:
        """(prior, init) float64 inverse-depth cells [h, w] of a depth [H, W] (:func:`depth_to_cell_disparity`)."""
        c = self.cfg
        prior, init = depth_to_cell_disparity(depth, c.depth_cell_min_valid, c.depth_cell_max_spread, c.min_depth)
        return prior.to(F64), init.to(F64)
