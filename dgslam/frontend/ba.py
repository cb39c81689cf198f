"""Dense bundle adjustment over keyframe poses and 1/8-grid inverse depths (paper 3.3, DROID eq. 4).

Energy (Gauss-Newton with Levenberg-Marquardt damping)::

    E(G, d) = sum_(i,j) || p*_ij - Pi(G_ij o Pi^-1(p_i, d_i)) ||^2_{W_ij}
            + alpha * sum_i sum_cells [D_i > 0] (1 / D_i - d_i)^2          (RGB-D prior)

``W_ij = diag(weight_ij)``; the caller multiplies the motion mask into ``weight`` (paper:
Sigma_ij * M), see :func:`dgslam.frontend.factor_graph.masked_weight`. Poses are world-to-camera
``G = T_cw`` perturbed on the left (:mod:`dgslam.geometry.projective`).

The normal equations ``[[B, E], [E^T, C]] [dx; dz] = [v; w]`` have a diagonal depth block C
(every depth appears only in its own cell's residuals), so depths are eliminated by the Schur
complement: ``(B - E C^-1 E^T) dx = v - E C^-1 w`` (solved by Cholesky), then
``dz = C^-1 (w - E^T dx)``. LM damping ``ep + lm * diag(B)`` is added to the pose block B before
the elimination (so one step is exactly the damped step of the full system, which the dense
reference :func:`ba_step_dense` solves directly); DROID's learned damping eta, or the constant
``disp_damping`` when the operator gives none, is added to C.

Everything is vectorised: per-edge blocks are summed with ``index_put_(accumulate=True)``; the
E C^-1 E^T product runs over pairs of (pose, depth-frame) blocks that share a depth frame.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import torch

from dgslam.geometry import se3
from dgslam.geometry.camera import Intrinsics
from dgslam.geometry.projective import reproject

Tensor = torch.Tensor


@dataclass
class BAParams:
    """Numerical settings of one bundle adjustment call (from :class:`FrontendConfig`)."""

    lm: float = 1e-4  # relative LM damping of the pose diagonal
    ep: float = 0.1  # absolute LM damping of the pose diagonal
    disp_damping: float = 1e-4  # added to the inverse-depth diagonal (besides eta)
    prior_weight: float = 0.0  # alpha of the sensor inverse-depth prior
    min_depth: float = 0.1  # metres, closer reprojections are invalid
    min_disp: float = 1e-3  # 1/m, inverse depths are clamped to at least this


@dataclass
class NormalEquations:
    """Assembled system for P free poses and K depth frames of ``h x w`` cells.

    B: [P, P, 6, 6]; v: [P, 6]; C: [K, hw]; w: [K, hw]
    E: [M, hw, 6] blocks; E_pose: [M] free-pose index; E_depth: [M] depth-frame index
    """

    B: Tensor
    v: Tensor
    C: Tensor
    w: Tensor
    E: Tensor
    E_pose: Tensor
    E_depth: Tensor


def _index_maps(N: int, fixed: Tensor, ii: Tensor, device) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    free = torch.nonzero(~fixed).flatten()
    fidx = torch.full((N,), -1, dtype=torch.long, device=device)
    fidx[free] = torch.arange(free.numel(), device=device)
    kframes = torch.unique(ii)
    kidx = torch.full((N,), -1, dtype=torch.long, device=device)
    kidx[kframes] = torch.arange(kframes.numel(), device=device)
    return free, fidx, kframes, kidx


def assemble(
    poses_cw: Tensor,
    disps: Tensor,
    intr: Intrinsics,
    ii: Tensor,
    jj: Tensor,
    target: Tensor,
    weight: Tensor,
    fixed: Tensor,
    params: BAParams,
    disp_prior: Optional[Tensor] = None,
    eta: Optional[Tensor] = None,
) -> tuple[NormalEquations, Tensor, Tensor, Tensor, Tensor]:
    """Build the normal equations (no damping on B yet).

    Returns (equations, free [P] pose indices, depth frames [K], fidx [N], kidx [N]).
    """
    N, h, w = disps.shape
    dev, dt = disps.device, disps.dtype
    rep = reproject(poses_cw, disps, intr, ii, jj, jacobians=True, min_depth=params.min_depth, source_jacobian=False)
    W = weight.to(dt) * rep.valid[..., None].to(dt)  # [E, h, w, 2]
    r = target.to(dt) - rep.coords
    Jj, Jd, Ad = rep.Jj, rep.Jd, rep.Ad
    free, fidx, kframes, kidx = _index_maps(N, fixed, ii, dev)
    P, K, hw = free.numel(), kframes.numel(), h * w

    # pose-pose blocks, as batched matrix products over the 2 * h * w residual rows of each edge. The source
    # Jacobian of an edge is Ji = -Jj Ad(G_ij) with one 6 x 6 Ad per edge, so every Ji term follows from the Jj
    # terms by 6 x 6 products (Hii = Ad^T Hjj Ad, Hij = -Ad^T Hjj, vi = -Ad^T vj, Ei = -Ej Ad): Ji is never formed
    E_ = ii.shape[0]
    Jj2 = Jj.reshape(E_, -1, 6)
    W2, r2 = W.reshape(E_, -1, 1), r.reshape(E_, -1, 1)
    WJj = Jj2 * W2
    WJjT = WJj.transpose(1, 2)
    AdT = Ad.transpose(1, 2)
    Hjj = torch.bmm(WJjT, Jj2)
    vj = torch.bmm(WJjT, r2)[..., 0]
    AtH = torch.bmm(AdT, Hjj)
    Hii, Hij = torch.bmm(AtH, Ad), -AtH
    vi = -torch.bmm(AdT, vj[..., None])[..., 0]
    fi, fj = fidx[ii], fidx[jj]
    # block sums by one-hot matrix products (fast, and deterministic on every device)
    pairs = torch.cat([fi * P + fi, fi * P + fj, fj * P + fi, fj * P + fj])
    okp = torch.cat([(fi >= 0) & (fi >= 0), (fi >= 0) & (fj >= 0), (fj >= 0) & (fi >= 0), (fj >= 0) & (fj >= 0)])
    Hs = torch.cat([Hii, Hij, Hij.transpose(-1, -2), Hjj])
    B = _scatter_sum(Hs[okp].reshape(-1, 36), pairs[okp], P * P).reshape(P, P, 6, 6)
    okv = torch.cat([fi >= 0, fj >= 0])
    v = _scatter_sum(torch.cat([vi, vj])[okv], torch.cat([fi, fj])[okv], P)

    # depth diagonal and pose-depth blocks (the depth of an edge is its source frame's)
    ki = kidx[ii]
    Jd2 = Jd.reshape(E_, -1, 1)
    # sums over the 2 residual rows of a cell as explicit adds: torch's CPU reduction over an axis of length 2 cost
    # ~4x the products (the two Ei/Ej sums were half of a window BA's assembly)
    Ce = _pair_sum((Jd2 * Jd2 * W2).reshape(E_, hw, 2), -1)
    we = _pair_sum((Jd2 * W2 * r2).reshape(E_, hw, 2), -1)
    C = _scatter_sum(Ce, ki, K)
    wv = _scatter_sum(we, ki, K)
    if disp_prior is not None and params.prior_weight > 0:
        pr = disp_prior[kframes].reshape(K, hw).to(dt)
        has = (pr > 0).to(dt) * params.prior_weight
        C = C + has
        wv = wv + has * (pr - disps[kframes].reshape(K, hw))
    C = C + params.disp_damping
    if eta is not None:
        C = C + eta[kframes].reshape(K, hw).to(dt)
    Ej = _pair_sum((WJj * Jd2).reshape(E_, hw, 2, 6), 2)  # sum over the 2 residual rows of a cell
    Ei = -torch.bmm(Ej, Ad)
    keys = torch.cat([fi * K + ki, fj * K + ki])
    vals = torch.cat([Ei, Ej])
    m = torch.cat([fi >= 0, fj >= 0])
    keys, vals = keys[m], vals[m]
    if keys.numel():
        uniq, inv = torch.unique(keys, return_inverse=True)
        Eb = _scatter_sum(vals.reshape(vals.shape[0], -1), inv, uniq.numel()).reshape(-1, hw, 6)
    else:
        uniq = keys
        Eb = torch.zeros(0, hw, 6, dtype=dt, device=dev)
    eq = NormalEquations(B=B, v=v, C=C, w=wv, E=Eb, E_pose=uniq // max(K, 1), E_depth=uniq % max(K, 1))
    return eq, free, kframes, fidx, kidx


def _pair_sum(x: Tensor, dim: int) -> Tensor:
    """``x.sum(dim)`` for an axis of length 2, as one add (the same values, several times faster on the CPU)."""
    a, b = x.unbind(dim)
    return a + b


def _scatter_sum(values: Tensor, index: Tensor, n: int) -> Tensor:
    """``out[k] = sum of values[index == k]``: ``values [R, ...]``, ``index [R]`` -> ``[n, ...]``.

    On the CPU an ``index_add_`` (sequential, so deterministic; O(R) where the one-hot product is O(n R) and took
    most of a window BA's assembly: BENCHMARKS.md "Speed"); elsewhere a one-hot matrix product (GPU scatters use
    atomics, whose order varies from run to run).
    """
    flat = values.reshape(values.shape[0], -1)
    if values.device.type == "cpu":
        out = torch.zeros(n, flat.shape[1], dtype=values.dtype, device=values.device).index_add_(0, index, flat)
    else:
        onehot = (index[None, :] == torch.arange(n, device=index.device)[:, None]).to(values.dtype)
        out = onehot @ flat
    return out.reshape((n,) + values.shape[1:])


def damp_pose_block(B: Tensor, lm: float, ep: float) -> Tensor:
    """``B + diag(ep + lm * diag(B))`` on the [P, P, 6, 6] block matrix."""
    P = B.shape[0]
    Bd = B.clone()
    idx = torch.arange(P, device=B.device)
    blk = Bd[idx, idx]  # [P, 6, 6] (a copy)
    diag = torch.diagonal(blk, dim1=-2, dim2=-1)
    Bd[idx, idx] = blk + torch.diag_embed(ep + lm * diag)
    return Bd


def solve_spd(A: Tensor, b: Tensor) -> Tensor:
    """Solve ``A x = b`` for symmetric ``A`` by Cholesky; if not positive definite, add diagonal
    damping (x10 the mean diagonal per try) and finally fall back to least squares."""
    A = 0.5 * (A + A.T)
    L, info = torch.linalg.cholesky_ex(A)
    if int(info) == 0:
        return torch.cholesky_solve(b[:, None], L)[:, 0]
    scale = A.diagonal().abs().mean().clamp_min(1e-12)
    eye = torch.eye(A.shape[0], dtype=A.dtype, device=A.device)
    for k in range(3):
        L, info = torch.linalg.cholesky_ex(A + (1e-6 * 10 ** (2 * k)) * scale * eye)
        if int(info) == 0:
            return torch.cholesky_solve(b[:, None], L)[:, 0]
    return torch.linalg.lstsq(A, b[:, None]).solution[:, 0]


def schur_solve(eq: NormalEquations, lm: float, ep: float, motion_only: bool = False) -> tuple[Tensor, Tensor]:
    """Solve the damped system by eliminating the depths: returns (dx [P, 6], dz [K, hw])."""
    P = eq.B.shape[0]
    Bd = damp_pose_block(eq.B, lm, ep)
    if motion_only:
        S = Bd.permute(0, 2, 1, 3).reshape(6 * P, 6 * P)
        dx = solve_spd(S, eq.v.reshape(-1)).reshape(P, 6) if P else eq.v.new_zeros(0, 6)
        return dx, torch.zeros_like(eq.w)
    Q = 1.0 / eq.C  # [K, hw]
    EQ = eq.E * Q[eq.E_depth][..., None]  # [M, hw, 6]
    S = Bd
    if eq.E.shape[0]:
        # S = B - sum_k E_k C_k^-1 E_k^T, one matrix product per depth frame k over all the pose blocks that share it
        # (gathering each pair of blocks first copied ~(poses per depth frame)^2 [hw, 6] blocks per solve)
        hw = eq.E.shape[1]
        keys, vals = [], []
        for k in torch.unique(eq.E_depth).tolist():
            sel = torch.nonzero(eq.E_depth == k).flatten()
            m = sel.numel()
            A = EQ[sel].permute(0, 2, 1).reshape(m * 6, hw)
            G = (A @ eq.E[sel].permute(0, 2, 1).reshape(m * 6, hw).T).reshape(m, 6, m, 6).permute(0, 2, 1, 3)
            pp = eq.E_pose[sel]
            keys.append((pp[:, None] * P + pp[None, :]).reshape(-1))
            vals.append(G.reshape(m * m, 6, 6))
        S = S - _scatter_sum(torch.cat(vals), torch.cat(keys), P * P).reshape(P, P, 6, 6)
        corr = torch.bmm(EQ.transpose(1, 2), eq.w[eq.E_depth][..., None])[..., 0]  # [M, 6]
        rhs = eq.v - _scatter_sum(corr, eq.E_pose, P)
    else:
        rhs = eq.v
    if P:
        Sm = S.permute(0, 2, 1, 3).reshape(6 * P, 6 * P)
        dx = solve_spd(Sm, rhs.reshape(-1)).reshape(P, 6)
    else:
        dx = eq.v.new_zeros(0, 6)
    # back-substitution: dz = C^-1 (w - E^T dx)
    back = eq.w.clone()
    if eq.E.shape[0] and P:
        etdx = torch.bmm(eq.E, dx[eq.E_pose][..., None])[..., 0]  # [M, hw]
        back = back - _scatter_sum(etdx, eq.E_depth, back.shape[0])
    dz = Q * back
    return dx, dz


def ba_step(
    poses_cw: Tensor,
    disps: Tensor,
    intr: Intrinsics,
    ii: Tensor,
    jj: Tensor,
    target: Tensor,
    weight: Tensor,
    fixed: Tensor,
    params: BAParams,
    disp_prior: Optional[Tensor] = None,
    eta: Optional[Tensor] = None,
    motion_only: bool = False,
) -> tuple[Tensor, Tensor]:
    """One damped Gauss-Newton step: returns (dxi [N, 6] left twists, 0 for fixed poses; dd [N, h, w])."""
    N, h, w = disps.shape
    eq, free, kframes, _, _ = assemble(poses_cw, disps, intr, ii, jj, target, weight, fixed, params, disp_prior, eta)
    dx, dz = schur_solve(eq, params.lm, params.ep, motion_only)
    dxi = torch.zeros(N, 6, dtype=disps.dtype, device=disps.device)
    dxi[free] = dx
    dd = torch.zeros_like(disps)
    if not motion_only:
        dd[kframes] = dz.reshape(-1, h, w)
    return dxi, dd


def apply_step(poses_cw: Tensor, disps: Tensor, dxi: Tensor, dd: Tensor, min_disp: float) -> tuple[Tensor, Tensor]:
    """Retract: ``G <- exp(dxi) G``, ``d <- max(d + dd, min_disp)``."""
    return se3.retract_left(poses_cw, dxi), (disps + dd).clamp_min(min_disp)


def dense_ba(
    poses_cw: Tensor,
    disps: Tensor,
    intr: Intrinsics,
    ii: Tensor,
    jj: Tensor,
    target: Tensor,
    weight: Tensor,
    fixed: Tensor,
    params: BAParams,
    iters: int = 2,
    disp_prior: Optional[Tensor] = None,
    eta: Optional[Tensor] = None,
    motion_only: bool = False,
) -> tuple[Tensor, Tensor]:
    """``iters`` Gauss-Newton steps of the dense BA.

    Args:
        poses_cw: [N, 4, 4] world-to-camera poses (float64 recommended).
        disps: [N, h, w] inverse depths (1/m).
        intr: intrinsics of the h x w grid.
        ii, jj: [E] long edge source/target indices into poses/disps.
        target: [E, h, w, 2] target correspondences (grid pixels); weight: [E, h, w, 2] >= 0,
            motion mask already multiplied in.
        fixed: [N] bool, poses held fixed (the gauge).
        params: numerical settings.
        disp_prior: [N, h, w] sensor inverse depth (1/m, 0 = none) for the RGB-D prior.
        eta: [N, h, w] extra inverse-depth damping (DROID's), or None.
        motion_only: optimise poses only.
    Returns:
        (poses_cw [N, 4, 4], disps [N, h, w])
    """
    for _ in range(iters):
        dxi, dd = ba_step(poses_cw, disps, intr, ii, jj, target, weight, fixed, params, disp_prior, eta, motion_only)
        poses_cw, disps = apply_step(poses_cw, disps, dxi, dd, params.min_disp)
    return poses_cw, disps


# ----------------------------------------------------------------------------- slow reference
def ba_step_dense(
    poses_cw: Tensor,
    disps: Tensor,
    intr: Intrinsics,
    ii: Tensor,
    jj: Tensor,
    target: Tensor,
    weight: Tensor,
    fixed: Tensor,
    params: BAParams,
    disp_prior: Optional[Tensor] = None,
    eta: Optional[Tensor] = None,
) -> tuple[Tensor, Tensor]:
    """Slow, obviously-correct twin of :func:`ba_step`: Jacobian by autograd, full dense solve.

    Same damping (pose diagonal ``ep + lm * diag``, depth diagonal ``disp_damping + eta``).
    Only for small problems (tests).
    """
    N, h, w = disps.shape
    dt = disps.dtype
    free = torch.nonzero(~fixed).flatten()
    kframes = torch.unique(ii)
    P, K = free.numel(), kframes.numel()

    def residuals(x: Tensor) -> Tensor:
        xi = torch.zeros(N, 6, dtype=dt)
        xi = xi.index_put((free,), x[: 6 * P].reshape(P, 6))
        dz = torch.zeros(N, h * w, dtype=dt).index_put((kframes,), x[6 * P :].reshape(K, h * w))
        G = se3.se3_exp(xi) @ poses_cw
        d = disps + dz.reshape(N, h, w)
        rep = reproject(G, d, intr, ii, jj, min_depth=params.min_depth)
        return (target.to(dt) - rep.coords).reshape(-1)

    x0 = torch.zeros(6 * P + K * h * w, dtype=dt)
    J = -torch.autograd.functional.jacobian(residuals, x0, vectorize=True)  # d coords / dx
    r = residuals(x0)
    rep = reproject(poses_cw, disps, intr, ii, jj, min_depth=params.min_depth)
    Wd = (weight.to(dt) * rep.valid[..., None].to(dt)).reshape(-1)
    H = J.T @ (Wd[:, None] * J)
    g = J.T @ (Wd * r)
    nd = K * h * w
    pose_diag = torch.arange(6 * P)
    H[pose_diag, pose_diag] += params.ep + params.lm * H[pose_diag, pose_diag]
    dd = torch.arange(6 * P, 6 * P + nd)
    extra = torch.full((nd,), params.disp_damping, dtype=dt)
    if eta is not None:
        extra = extra + eta[kframes].reshape(-1).to(dt)
    if disp_prior is not None and params.prior_weight > 0:
        pr = disp_prior[kframes].reshape(-1).to(dt)
        has = (pr > 0).to(dt) * params.prior_weight
        extra = extra + has
        g[dd] += has * (pr - disps[kframes].reshape(-1))
    H[dd, dd] += extra
    x = torch.linalg.solve(H, g)
    dxi = torch.zeros(N, 6, dtype=dt)
    dxi[free] = x[: 6 * P].reshape(P, 6)
    ddisp = torch.zeros(N, h * w, dtype=dt)
    ddisp[kframes] = x[6 * P :].reshape(K, h * w)
    return dxi, ddisp.reshape(N, h, w)
