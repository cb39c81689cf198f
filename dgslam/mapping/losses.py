"""Rendering losses of mapping (paper eqs. (11)-(12)) and tracking (paper eq. (10)): masked L1 and masked SSIM.

All images are channel-first: colour ``[3, H, W]`` in [0, 1], depth ``[H, W]`` metres, masks ``[H, W]`` bool.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F

Tensor = torch.Tensor


def gaussian_window(size: int, sigma: float, dtype=torch.float32, device=None) -> Tensor:
    """Normalised 1D Gaussian ``[size]`` (pixels)."""
    x = torch.arange(size, dtype=dtype, device=device) - (size - 1) / 2.0
    g = torch.exp(-(x * x) / (2.0 * sigma * sigma))
    return g / g.sum()


def ssim_map(x: Tensor, y: Tensor, window: int = 11, sigma: float = 1.5, c1: float = 0.01**2, c2: float = 0.03**2) -> Tensor:
    """Per-pixel SSIM of ``x, y [C, H, W]`` (data range 1) with a Gaussian window -> ``[C, H, W]``.

    Borders use zero padding of the local statistics' inputs, as 3DGS does; interior pixels agree with
    ``skimage.metrics.structural_similarity(gaussian_weights=True, sigma, use_sample_covariance=False)``.
    """
    if x.shape != y.shape or x.dim() != 3:
        raise ValueError(f"ssim_map: need two [C, H, W] images of one shape, got {tuple(x.shape)} and {tuple(y.shape)}")
    C = x.shape[0]
    g = gaussian_window(window, sigma, x.dtype, x.device)
    pad = window // 2
    # the five local statistics of every channel in one separable filter pass: [5C, H, W]
    stack = torch.cat([x, y, x * x, y * y, x * y], 0)[None]
    k = 5 * C
    t = F.conv2d(F.pad(stack, (pad, pad, 0, 0)), g.view(1, 1, 1, -1).expand(k, 1, 1, window), groups=k)
    t = F.conv2d(F.pad(t, (0, 0, pad, pad)), g.view(1, 1, -1, 1).expand(k, 1, window, 1), groups=k)[0]
    mu_x, mu_y, exx, eyy, exy = t.split(C, 0)
    sxx = exx - mu_x * mu_x
    syy = eyy - mu_y * mu_y
    sxy = exy - mu_x * mu_y
    num = (2 * mu_x * mu_y + c1) * (2 * sxy + c2)
    den = (mu_x * mu_x + mu_y * mu_y + c1) * (sxx + syy + c2)
    return num / den


def masked_ssim(render: Tensor, target: Tensor, mask: Tensor | None, window: int = 11, sigma: float = 1.5) -> Tensor:
    """Mean SSIM over ``mask`` pixels (scalar).

    Masked-out pixels of the render are replaced by the target (no gradient there), so a dynamic object in the
    input does not pull on the static map through the SSIM windows that straddle the mask's border.
    """
    if mask is None:
        return ssim_map(render, target, window, sigma).mean()
    m = mask.to(render.dtype)[None]
    mixed = render * m + target.detach() * (1 - m)
    s = ssim_map(mixed, target, window, sigma)
    n = m.sum() * render.shape[0]
    return (s * m).sum() / n.clamp_min(1.0)


def masked_l1(render: Tensor, target: Tensor, mask: Tensor, weight: Tensor | None = None) -> Tensor:
    """Mean absolute error over ``mask [H, W]`` pixels (all channels of ``[C, H, W]`` or ``[H, W]`` inputs); 0 when empty.

    ``weight [H, W]``: per-pixel weights of the absolute errors; the mean still divides by the number of mask pixels,
    so a keyframe whose weights are all below 1 counts less than one with weights 1.
    """
    diff = (render - target).abs()
    m = mask.to(render.dtype)
    if weight is not None:
        w = m * weight.to(render.dtype)
        if diff.dim() == 3:
            return (diff * w[None]).sum() / (m.sum() * diff.shape[0]).clamp_min(1.0)
        return (diff * w).sum() / m.sum().clamp_min(1.0)
    if diff.dim() == 3:
        return (diff * m[None]).sum() / (m.sum() * diff.shape[0]).clamp_min(1.0)
    return (diff * m).sum() / m.sum().clamp_min(1.0)


def mapping_loss(
    color: Tensor,
    depth: Tensor,
    target_color: Tensor,
    target_depth: Tensor,
    static: Tensor,
    w_color: float,
    w_ssim: float,
    w_depth: float,
    ssim_window: int = 11,
    ssim_sigma: float = 1.5,
    weight: Tensor | None = None,
) -> tuple[Tensor, dict[str, float]]:
    """Paper eq. (12): ``w_color L1(colour) + w_ssim (1 - SSIM) + w_depth L1(depth)``, all over static pixels.

    Args:
        color, target_color: ``[3, H, W]``; depth, target_depth: ``[H, W]`` metres (target 0 = invalid);
        static: ``[H, W]`` bool, True = static in the motion mask.
        weight: optional ``[H, W]`` pixel trust weights of the L1 terms (:mod:`dgslam.mapping.trust`).
    Returns:
        (scalar loss, {"color", "ssim", "depth"} parts as floats)
    """
    l_color = masked_l1(color, target_color, static, weight)
    valid = static & (target_depth > 0)
    l_depth = masked_l1(depth, target_depth, valid, weight)
    s = masked_ssim(color, target_color, static, ssim_window, ssim_sigma) if w_ssim > 0 else color.new_ones(())
    loss = w_color * l_color + w_ssim * (1 - s) + w_depth * l_depth
    if not math.isfinite(float(loss.detach())):
        raise FloatingPointError("mapping loss is not finite (render or inputs hold NaN/inf)")
    return loss, {"color": float(l_color.detach()), "ssim": float(s.detach()), "depth": float(l_depth.detach())}
