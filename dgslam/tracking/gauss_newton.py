"""Normal equations of fine tracking as a robust least-squares problem (Gauss-Newton / Levenberg-Marquardt).

Unknowns: the left twist ``xi [6]`` of the world-to-camera pose and, with exposure compensation, the frame's affine
brightness ``(a, b)``: the map's colour ``C`` is seen as ``exp(a) C + b`` (MonoGS / Photo-SLAM style, one gain and
bias per frame, all channels). The cost is paper eq. (10)'s weighted L1,

    w_color * mean_{colour pixels, 3 channels} |exp(a) C + b - I|  +  w_depth * mean_{depth pixels} |D - D_sensor|,

minimised by iteratively reweighted least squares: the L1 term of a residual ``r`` is replaced by
``r^2 / (2 max(|r|, delta))`` (Huber's quadratic core of half-width ``delta``, L1 beyond it), whose Gauss-Newton
weight is ``1 / max(|r|, delta)``; ``delta`` is ``tracking.gn_delta_color`` / ``tracking.gn_delta_depth``. Pixel trust
weights (:mod:`dgslam.tracking.trust`) multiply both terms.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import torch

from dgslam.tracking.jacobian import PoseJacobian

Tensor = torch.Tensor


@dataclass
class Residuals:
    """Residuals of one render: ``color [3, H, W]`` (prediction minus image), ``depth [H, W]`` (rendered minus sensor),
    the pixel sets they count over (``color_mask``, ``depth_mask`` ``[H, W]`` bool) and pixel weights ``[H, W]``."""

    color: Tensor
    depth: Tensor
    color_mask: Tensor
    depth_mask: Tensor
    weight: Optional[Tensor] = None


def weighted_l1(res: Residuals, w_color: float, w_depth: float) -> float:
    """The cost above (weighted means of the absolute residuals; pixel weights included)."""
    wpix = res.weight if res.weight is not None else torch.ones_like(res.depth)
    wc = wpix * res.color_mask
    wd = wpix * res.depth_mask
    lc = (res.color.abs() * wc[None]).sum() / (3 * wc.sum()).clamp_min(1e-12)
    ld = (res.depth.abs() * wd).sum() / wd.sum().clamp_min(1e-12)
    return float(w_color * lc + w_depth * ld)


def normal_equations(res: Residuals, jac: PoseJacobian, base_color: Tensor, gain: float, exposure: bool,
                     w_color: float, w_depth: float, delta_color: float, delta_depth: float) -> tuple[Tensor, Tensor]:
    """Gauss-Newton system ``(H [n, n], g [n])`` of the IRLS cost, ``n = 8`` with exposure (``xi``, ``a``, ``b``)
    else 6; the step is ``-(H + damping)^-1 g``.

    ``base_color [3, H, W]``: the render's colour ``C`` (before exposure); ``gain = exp(a)``.
    Only pixels where the Jacobian is valid enter (the cost itself counts every masked pixel).
    """
    wpix = res.weight if res.weight is not None else torch.ones_like(res.depth)
    wc = wpix * (res.color_mask & jac.valid)
    wd = wpix * (res.depth_mask & jac.valid)
    nc = (3 * (wpix * res.color_mask).sum()).clamp_min(1e-12)
    nd = (wpix * res.depth_mask).sum().clamp_min(1e-12)
    n = 8 if exposure else 6
    # colour rows: [3 * P, n]
    sel_c = wc > 0
    rc = res.color[:, sel_c].reshape(-1)  # [3P]
    Jc = gain * jac.color[:, sel_c].reshape(-1, 6)
    if exposure:
        Cc = base_color[:, sel_c].reshape(-1, 1)
        Jc = torch.cat([Jc, gain * Cc, torch.ones_like(Cc)], 1)
    omega_c = (w_color / nc) * wc[sel_c].repeat(3) / rc.abs().clamp_min(delta_color)
    H = (Jc * omega_c[:, None]).T @ Jc
    g = (Jc * omega_c[:, None]).T @ rc
    sel_d = wd > 0
    if bool(sel_d.any()):
        rd = res.depth[sel_d]
        Jd = jac.depth[sel_d]
        if exposure:
            Jd = torch.cat([Jd, torch.zeros_like(Jd[:, :2])], 1)
        omega_d = (w_depth / nd) * wd[sel_d] / rd.abs().clamp_min(delta_depth)
        H = H + (Jd * omega_d[:, None]).T @ Jd
        g = g + (Jd * omega_d[:, None]).T @ rd
    assert H.shape == (n, n)
    return H, g


def damped_step(H: Tensor, g: Tensor, lam: float, ridge: Optional[Tensor] = None) -> Tensor:
    """Levenberg-Marquardt step ``-(H + lam diag(H) + ridge)^-1 g`` in float64 (``ridge [n]``: an extra diagonal)."""
    H = H.to(torch.float64)
    g = g.to(torch.float64)
    d = torch.diagonal(H).clamp_min(1e-12)
    A = H + torch.diag(lam * d + (0 if ridge is None else ridge.to(torch.float64)))
    try:
        return -torch.linalg.solve(A, g)
    except RuntimeError:
        return -torch.linalg.lstsq(A, g[:, None]).solution[:, 0]
