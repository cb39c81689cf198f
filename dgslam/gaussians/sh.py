"""Real spherical harmonics up to degree 3, in the basis and sign convention of 3D Gaussian Splatting.

A Gaussian's colour is ``c = max(sum_k sh[k] * Y_k(d) + 0.5, 0)`` with ``d`` the unit view direction
(from the camera centre to the Gaussian mean, world frame) and ``sh`` its ``[16, 3]`` coefficients
(``(degree + 1)^2`` of them are used). Coefficient 0 is the "DC" term: ``rgb = C0 * sh[0] + 0.5``.
"""
from __future__ import annotations

import torch

Tensor = torch.Tensor

C0 = 0.28209479177387814
C1 = 0.4886025119029199
C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
C3 = (
    -0.5900435899266435,
    2.890611442640554,
    -0.4570457994644658,
    0.3731763325901154,
    -0.4570457994644658,
    1.445305721320277,
    -0.5900435899266435,
)
MAX_DEGREE = 3


def num_sh_coeffs(degree: int) -> int:
    """Number of coefficients per colour channel for ``degree`` (0..3): ``(degree + 1)^2``."""
    if not 0 <= degree <= MAX_DEGREE:
        raise ValueError(f"SH degree must be in 0..{MAX_DEGREE}, got {degree}")
    return (degree + 1) ** 2


def sh_basis(dirs: Tensor, degree: int) -> Tensor:
    """Basis values ``Y_k(d)``: unit directions ``[..., 3]`` -> ``[..., (degree+1)^2]``."""
    n = num_sh_coeffs(degree)
    x, y, z = dirs.unbind(-1)
    out = [torch.full_like(x, C0)]
    if degree >= 1:
        out += [-C1 * y, C1 * z, -C1 * x]
    if degree >= 2:
        xx, yy, zz = x * x, y * y, z * z
        out += [
            C2[0] * x * y,
            C2[1] * y * z,
            C2[2] * (2 * zz - xx - yy),
            C2[3] * x * z,
            C2[4] * (xx - yy),
        ]
    if degree >= 3:
        out += [
            C3[0] * y * (3 * xx - yy),
            C3[1] * x * y * z,
            C3[2] * y * (4 * zz - xx - yy),
            C3[3] * z * (2 * zz - 3 * xx - 3 * yy),
            C3[4] * x * (4 * zz - xx - yy),
            C3[5] * z * (xx - yy),
            C3[6] * x * (xx - 3 * yy),
        ]
    assert len(out) == n
    return torch.stack(out, -1)


def eval_sh(sh: Tensor, dirs: Tensor, degree: int) -> Tensor:
    """Raw SH value (no offset, no clamp): ``sh [N, K>=(degree+1)^2, 3]``, ``dirs [N, 3]`` unit -> ``[N, 3]``."""
    n = num_sh_coeffs(degree)
    if sh.shape[-2] < n:
        raise ValueError(f"SH degree {degree} needs {n} coefficients per channel, got {sh.shape[-2]}")
    basis = sh_basis(dirs, degree)  # [N, n]
    if n == 1:
        return basis * sh[..., 0, :]
    return torch.matmul(basis.unsqueeze(-2), sh[..., :n, :]).squeeze(-2)  # one batched matmul (hot path)


def sh_to_color(sh: Tensor, dirs: Tensor, degree: int) -> Tensor:
    """Colour of each Gaussian seen along ``dirs``: ``max(eval_sh + 0.5, 0)``, ``[N, 3]``."""
    return (eval_sh(sh, dirs, degree) + 0.5).clamp_min(0.0)


def rgb_to_sh_dc(rgb: Tensor) -> Tensor:
    """RGB in [0, 1] ``[..., 3]`` -> the DC coefficient that reproduces it: ``(rgb - 0.5) / C0``."""
    return (rgb - 0.5) / C0


def sh_dc_to_rgb(dc: Tensor) -> Tensor:
    """Inverse of :func:`rgb_to_sh_dc`."""
    return dc * C0 + 0.5
