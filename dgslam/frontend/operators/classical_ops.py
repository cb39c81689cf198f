"""The pixel-level helpers of the classical flow operator (:mod:`dgslam.frontend.operators.classical`): grey levels,
blocks of the 1/8 grid at flow resolution, sampling, hole filling, robust weights and the per-cell and per-edge fits.
Each takes tensors and returns tensors; none holds state."""
from __future__ import annotations

from typing import Optional

import torch
import torch.nn.functional as F

Tensor = torch.Tensor


def to_gray(image: Tensor) -> Tensor:
    """RGB [3, H, W] in [0, 1] -> luminance [H, W] in [0, 1] (ITU-R BT.601)."""
    if image.dim() != 3 or image.shape[0] != 3:
        raise ValueError(f"image must be [3, H, W] RGB, got {tuple(image.shape)}")
    w = torch.tensor([0.299, 0.587, 0.114], dtype=image.dtype, device=image.device)
    return (image * w[:, None, None]).sum(0).clamp(0.0, 1.0)


def blocks(x: Tensor, B: int) -> Tensor:
    """[..., h*B, w*B] -> [..., h, w, B*B] (the pixels of each B x B block, row-major)."""
    *lead, H, W = x.shape
    h, w = H // B, W // B
    x = x.reshape(*lead, h, B, w, B).transpose(-3, -2)
    return x.reshape(*lead, h, w, B * B)


def upsample_cells(x: Tensor, B: int) -> Tensor:
    """Cell field [C, h, w] -> pixel field [C, h*B, w*B], bilinear through the cell centres."""
    if B == 1:
        return x
    return F.interpolate(x[None], scale_factor=B, mode="bilinear", align_corners=False)[0]


def sample_grid(x: Tensor, y: Tensor, H: int, W: int) -> Tensor:
    """grid_sample's normalised grid ``[1, 1, N, 2]`` for pixel coords x, y (any equal shapes, pixel centres at
    integers) in an image of ``H x W``: build it once when several images are sampled at the same points."""
    return torch.stack([(x + 0.5) * (2.0 / W) - 1.0, (y + 0.5) * (2.0 / H) - 1.0], -1).reshape(1, 1, -1, 2)


def sample_at(img: Tensor, grid: Tensor, shape: tuple[int, ...], mode: str = "bilinear") -> Tensor:
    """Sample img [C, H, W] at a :func:`sample_grid` -> ``[C, *shape]`` (border value outside the image)."""
    out = F.grid_sample(img[None], grid, mode=mode, padding_mode="border", align_corners=False)
    return out.reshape(img.shape[0], *shape)


def sample(img: Tensor, xy: Tensor, mode: str = "bilinear") -> Tensor:
    """Sample img [C, H, W] at pixel coords xy [..., 2] (x, y; pixel centres at integers) -> [C, ...].

    Outside the image the border value is returned (callers mask out-of-bounds separately).
    """
    _, H, W = img.shape
    return sample_at(img, sample_grid(xy[..., 0], xy[..., 1], H, W), tuple(xy.shape[:-1]), mode)


def fill_invalid(field: Tensor, ok: Tensor, max_iters: int = 64) -> Tensor:
    """Fill the cells of field [h, w, C] where ok [h, w] is False from their valid neighbours.

    Repeated 3 x 3 normalised averaging (each pass grows the filled region by one cell), so a hole
    takes the smooth continuation of its border instead of a constant; zeros when nothing is valid.
    """
    if bool(ok.all()) or not bool(ok.any()):
        return field if bool(ok.any()) else torch.zeros_like(field)
    x = (field * ok[..., None]).permute(2, 0, 1)[None]
    m = ok[None, None].to(field.dtype)
    for _ in range(max_iters):
        num = F.avg_pool2d(x, 3, 1, 1, count_include_pad=False)
        den = F.avg_pool2d(m, 3, 1, 1, count_include_pad=False)
        grow = (m == 0) & (den > 0)
        x = torch.where(grow, num / den.clamp_min(1e-12), x)
        m = torch.where(grow, torch.ones_like(m), m)
        if bool((m > 0).all()):
            break
    return x[0].permute(1, 2, 0)


def gauss_weight(x: Tensor, sigma: float) -> Tensor:
    """``exp(-(x / sigma)^2)``, elementwise. The exponent is clamped at 80 (a weight of 1.8e-35 instead of an exact
    or denormal zero): torch's CPU exp takes a slow path, ~15x, on every element whose result underflows, and wild
    residuals (occlusions, movers) are common."""
    return torch.exp(-((x / sigma) ** 2).clamp(max=80.0))


def block_affine_intercept(flow: Tensor, w: Tensor, B: int, ridge: float) -> Tensor:
    """Value at each block centre of a weighted affine fit of a pixel field.

    flow: [2, h*B, w*B]; w: [h*B, w*B] weights >= 0 -> [h, w, 2]. The slope terms carry a ridge
    penalty ``ridge * sum(w)`` (per unit slope, in units of pixels^2), so nearly-empty blocks fall back
    to the weighted mean. Centre of block k is pixel kB + (B - 1) / 2.
    """
    d = torch.arange(B, dtype=flow.dtype, device=flow.device) - (B - 1) / 2.0
    dy, dx = torch.meshgrid(d, d, indexing="ij")
    A = torch.stack([torch.ones_like(dx), dx, dy], -1).reshape(B * B, 3)  # [B*B, 3]
    wb = blocks(w, B)  # [h, w, BB]
    fb = blocks(flow, B)  # [2, h, w, BB]
    hc, wc = wb.shape[:2]
    # as matrix products over the block's pixels (a three-operand einsum took ~15x as long on the CPU)
    M = (wb.reshape(hc * wc, B * B) @ (A[:, :, None] * A[:, None, :]).reshape(B * B, 9)).reshape(hc, wc, 3, 3)
    sw = wb.sum(-1).clamp_min(1e-12)
    reg = torch.diag(torch.tensor([1e-9, 1.0, 1.0], dtype=flow.dtype, device=flow.device))
    M = M + ridge * sw[..., None, None] * reg
    C = fb.shape[0]
    rhs = ((wb * fb).reshape(C, hc * wc, B * B) @ A).permute(1, 2, 0).reshape(hc, wc, 3, C)  # [h, w, 3, 2]
    sol = torch.linalg.solve(M, rhs)  # [h, w, 3, 2]: rows intercept, d/dx, d/dy
    return sol[..., 0, :]


def rigid_depth_fit(u: Tensor, v: Tensor, za: Tensor, zb: Tensor, iters: int, scale: float) -> Optional[Tensor]:
    """Robust LS fit of ``zb = a1 u za + a2 v za + a3 za + a4`` (u, v normalised to ~[-1, 1]).

    All inputs [N]. Returns the coefficients [4] or None when N < 16. IRLS with Geman-McClure weights
    on the relative residual (scale ``scale``).
    """
    if u.numel() < 16:
        return None
    X = torch.stack([u * za, v * za, za, torch.ones_like(za)], -1).double()
    y = zb.double()
    wr = torch.ones_like(y)
    coef = None
    for _ in range(max(1, iters)):
        Xw = X * wr[:, None]
        M = Xw.T @ X + 1e-9 * torch.eye(4, dtype=X.dtype, device=X.device)
        coef = torch.linalg.solve(M, Xw.T @ y)
        r = (X @ coef - y) / y.clamp_min(1e-6)
        wr = 1.0 / (1.0 + (r / scale) ** 2) ** 2  # Geman-McClure: outliers fade out
    return coef.to(za.dtype)
