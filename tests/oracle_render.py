"""Brute-force float64 oracle of the render spec, written apart from the production code on purpose.

Dense: every pixel against every Gaussian (no tiles, no radii), explicit 3x3 covariances and a matrix
inverse for the conic, a literal front-to-back loop over depth-sorted Gaussians. Differentiable by autograd,
so it is also the gradient reference. Only for small scenes (memory ~ pixels x Gaussians).
"""
from __future__ import annotations

import torch

Tensor = torch.Tensor

# Real SH basis of 3DGS, as (constant, monomial) terms: Y_k(x, y, z) = sum c * x^a y^b z^c.
_SH_TERMS = [
    [(0.28209479177387814, (0, 0, 0))],
    [(-0.4886025119029199, (0, 1, 0))],
    [(0.4886025119029199, (0, 0, 1))],
    [(-0.4886025119029199, (1, 0, 0))],
    [(1.0925484305920792, (1, 1, 0))],
    [(-1.0925484305920792, (0, 1, 1))],
    [(0.31539156525252005 * 2, (0, 0, 2)), (-0.31539156525252005, (2, 0, 0)), (-0.31539156525252005, (0, 2, 0))],
    [(-1.0925484305920792, (1, 0, 1))],
    [(0.5462742152960396, (2, 0, 0)), (-0.5462742152960396, (0, 2, 0))],
    [(-0.5900435899266435 * 3, (2, 1, 0)), (0.5900435899266435, (0, 3, 0))],
    [(2.890611442640554, (1, 1, 1))],
    [(-0.4570457994644658 * 4, (0, 1, 2)), (0.4570457994644658, (2, 1, 0)), (0.4570457994644658, (0, 3, 0))],
    [(0.3731763325901154 * 2, (0, 0, 3)), (-0.3731763325901154 * 3, (2, 0, 1)), (-0.3731763325901154 * 3, (0, 2, 1))],
    [(-0.4570457994644658 * 4, (1, 0, 2)), (0.4570457994644658, (3, 0, 0)), (0.4570457994644658, (1, 2, 0))],
    [(1.445305721320277, (2, 0, 1)), (-1.445305721320277, (0, 2, 1))],
    [(-0.5900435899266435, (3, 0, 0)), (0.5900435899266435 * 3, (1, 2, 0))],
]


def _sh_color(sh: Tensor, d: Tensor, degree: int) -> Tensor:
    val = torch.zeros(sh.shape[0], 3, dtype=sh.dtype, device=sh.device)
    for k in range((degree + 1) ** 2):
        y = sum(c * d[:, 0] ** a * d[:, 1] ** b * d[:, 2] ** e for c, (a, b, e) in _SH_TERMS[k])
        val = val + y[:, None] * sh[:, k, :]
    return torch.clamp(val + 0.5, min=0.0)


def _rot_xyzw(q: Tensor) -> Tensor:
    """Rotation matrices from xyzw quaternions via the (w, v) Hamilton product form R = (w^2 - v.v) I + 2 v v^T + 2 w [v]x."""
    q = q / torch.linalg.norm(q, dim=-1, keepdim=True)
    v, w = q[:, :3], q[:, 3]
    eye = torch.eye(3, dtype=q.dtype, device=q.device)
    vx = torch.zeros(q.shape[0], 3, 3, dtype=q.dtype, device=q.device)
    vx[:, 0, 1], vx[:, 0, 2], vx[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    vx = vx - vx.transpose(1, 2)
    return (w * w - (v * v).sum(-1))[:, None, None] * eye + 2 * v[:, :, None] * v[:, None, :] + 2 * w[:, None, None] * vx


def oracle_render(
    means: Tensor,
    quats: Tensor,
    scales: Tensor,
    opacities: Tensor,
    sh: Tensor,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    width: int,
    height: int,
    world_to_camera: Tensor,
    background: Tensor,
    near: float = 0.01,
    sh_degree: int = 3,
    colors: Tensor | None = None,
):
    """Returns ``(color [3, H, W], depth [H, W], alpha [H, W])`` by the spec, computed in float64."""
    d64 = torch.float64
    means, quats, scales, opacities, sh = (t.to(d64) for t in (means, quats, scales, opacities, sh))
    Tcw = world_to_camera.to(d64)
    background = background.to(d64)
    Rcw, tcw = Tcw[:3, :3], Tcw[:3, 3]
    pc = torch.einsum("ij,nj->ni", Rcw, means) + tcw
    keep = pc[:, 2] > near
    idx = torch.nonzero(keep).flatten()
    pc, m_w = pc[idx], means[idx]
    R = _rot_xyzw(quats[idx])
    S2 = torch.diag_embed(scales[idx] ** 2)
    cov_w = R @ S2 @ R.transpose(1, 2)
    cov_c = Rcw @ cov_w @ Rcw.T
    z = pc[:, 2]
    lx, ly = 1.3 * 0.5 * width / fx, 1.3 * 0.5 * height / fy
    xz = torch.clamp(pc[:, 0] / z, -lx, lx)
    yz = torch.clamp(pc[:, 1] / z, -ly, ly)
    J = torch.zeros(len(idx), 2, 3, dtype=d64)
    J[:, 0, 0] = fx / z
    J[:, 0, 2] = -fx * xz / z
    J[:, 1, 1] = fy / z
    J[:, 1, 2] = -fy * yz / z
    cov2 = J @ cov_c @ J.transpose(1, 2) + 0.3 * torch.eye(2, dtype=d64)
    det = torch.linalg.det(cov2)
    good = torch.nonzero(det > 0).flatten()
    idx, pc, m_w, cov2, z = idx[good], pc[good], m_w[good], cov2[good], z[good]
    conic = torch.linalg.inv(cov2)  # [M, 2, 2]
    mean2 = torch.stack([fx * pc[:, 0] / z + cx, fy * pc[:, 1] / z + cy], -1)
    if colors is None:
        cam_c = -Rcw.T @ tcw
        dirs = m_w - cam_c
        dirs = dirs / torch.linalg.norm(dirs, dim=-1, keepdim=True)
        col = _sh_color(sh[idx], dirs, sh_degree)
    else:
        col = colors.to(d64)[idx]
    op = opacities[idx]

    # Sort by depth; ties by original Gaussian index (idx is ascending, so a stable sort keeps index order).
    order = torch.sort(z.detach(), stable=True).indices
    vv, uu = torch.meshgrid(torch.arange(height, dtype=d64), torch.arange(width, dtype=d64), indexing="ij")
    pix = torch.stack([uu.reshape(-1), vv.reshape(-1)], -1)  # [P, 2]
    P = pix.shape[0]
    T = torch.ones(P, dtype=d64)
    active = torch.ones(P, dtype=torch.bool)
    out_c = torch.zeros(P, 3, dtype=d64)
    out_d = torch.zeros(P, dtype=d64)
    out_w = torch.zeros(P, dtype=d64)
    for g in order.tolist():
        d = pix - mean2[g]  # [P, 2]
        power = -0.5 * torch.einsum("pi,ij,pj->p", d, conic[g], d)
        a = torch.clamp(op[g] * torch.exp(power), max=0.99)
        use = active & (power <= 0) & (a >= 1.0 / 255.0)
        nT = T * (1 - a)
        stop = use & (nT < 1e-4)
        active = active & ~stop
        use = use & ~stop
        w = torch.where(use, a * T, torch.zeros_like(T))
        out_c = out_c + w[:, None] * col[g]
        out_d = out_d + w * z[g]
        out_w = out_w + w
        T = torch.where(use, nT, T)
    color = out_c + T[:, None] * background
    alpha = 1 - T
    okw = out_w > 1e-6
    depth = torch.where(okw, out_d / torch.where(okw, out_w, torch.ones_like(out_w)), torch.zeros_like(out_d))
    return color.T.reshape(3, height, width), depth.reshape(height, width), alpha.reshape(height, width)
