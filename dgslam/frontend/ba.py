"""Dense bundle adjustment over keyframe poses and 1/8-grid inverse depths (paper 3.3, DROID eq. 4).

Energy (Gauss-Newton with Levenberg-Marquardt damping)::

    E(G, d) = sum_(i,j) || p*_ij - Pi(G_ij o Pi^-1(p_i, d_i)) ||^2_{W_ij}
            + alpha * sum_i sum_cells [D_i > 0] (1 / D_i - d_i)^2          (RGB-D prior)

``W_ij = diag(weight_ij)``; the caller multiplies the motion mask into ``weight`` (paper:
Sigma_ij * M), see :func:`dgslam.frontend.cells.masked_weight`. Poses are world-to-camera
``G = T_cw`` perturbed on the left (:mod:`dgslam.geometry.projective`).

The normal equations ``[[B, E], [E^T, C]] [dx; dz] = [v; w]`` have a diagonal depth block C
(every depth appears only in its own cell's residuals), so depths are eliminated by the Schur
complement: ``(B - E C^-1 E^T) dx = v - E C^-1 w`` (solved by Cholesky), then
``dz = C^-1 (w - E^T dx)``. LM damping ``ep + lm * diag(B)`` is added to the pose block B before
the elimination (so one step is exactly the damped step of the full system, which the dense
reference :func:`dgslam.frontend.ba_reference.ba_step_dense` solves directly); DROID's learned damping eta, or the constant
``disp_damping`` when the operator gives none, is added to C.

Everything is vectorised: per-edge blocks are summed by :func:`_scatter_sum`; the Jacobians come in the planar
layout of :func:`dgslam.geometry.projective.reproject` (``planar=True``: one contiguous plane of cells per entry), so
the products over cells are batched matrix products without copies; E C^-1 E^T is one product per depth frame.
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
    E: [M, 6, hw] blocks (twist component, cell); E_pose: [M] free-pose index; E_depth: [M] depth-frame index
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
    pose_prior: Optional[tuple[Tensor, Tensor]] = None,
) -> tuple[NormalEquations, Tensor, Tensor, Tensor, Tensor]:
    """Build the normal equations (no damping on B yet).

    ``pose_prior``: ``(prior_cw [N, 4, 4], info [N, 6, 6])``, a Gaussian prior ``1/2 e^T info e`` on each pose with
    ``e = log(G prior^-1)`` (the left error, linearised with an identity Jacobian; zero ``info`` = no prior).
    Returns (equations, free [P] pose indices, depth frames [K], fidx [N], kidx [N]).
    """
    N, h, w = disps.shape
    dev, dt = disps.device, disps.dtype
    rep = reproject(poses_cw, disps, intr, ii, jj, jacobians=True, min_depth=params.min_depth, planar=True)
    E_ = ii.shape[0]
    hw = h * w
    # residual rows in the planar layout of the Jacobians: [E, 2, hw] (row u/v, cell)
    W = (weight.to(dt) * rep.valid[..., None].to(dt)).reshape(E_, hw, 2).transpose(1, 2)
    r = (target.to(dt) - rep.coords).reshape(E_, hw, 2).transpose(1, 2)
    Jj, Jd, Ad = rep.Jj, rep.Jd, rep.Ad  # [E, 6, 2, hw], [E, 2, hw], [E, 6, 6]
    free, fidx, kframes, kidx = _index_maps(N, fixed, ii, dev)
    P, K = free.numel(), kframes.numel()

    # pose-pose blocks, as batched matrix products over the 2 * h * w residual rows of each edge. The source
    # Jacobian of an edge is Ji = -Jj Ad(G_ij) with one 6 x 6 Ad per edge, so every Ji term follows from the Jj
    # terms by 6 x 6 products (Hii = Ad^T Hjj Ad, Hij = -Ad^T Hjj, vi = -Ad^T vj, Ei = -Ej Ad): Ji is never formed
    WJ = Jj * W[:, None]  # [E, 6, 2, hw]
    WJ2, Jj2 = WJ.reshape(E_, 6, 2 * hw), Jj.reshape(E_, 6, 2 * hw)
    Hjj = torch.bmm(WJ2, Jj2.transpose(1, 2))
    vj = torch.bmm(WJ2, r.reshape(E_, 2 * hw, 1))[..., 0]
    AdT = Ad.transpose(1, 2)
    AtH = torch.bmm(AdT, Hjj)
    Hii, Hij = torch.bmm(AtH, Ad), -AtH
    vi = -torch.bmm(AdT, vj[..., None])[..., 0]
    fi, fj = fidx[ii], fidx[jj]
    pairs = torch.cat([fi * P + fi, fi * P + fj, fj * P + fi, fj * P + fj])
    okp = torch.cat([(fi >= 0) & (fi >= 0), (fi >= 0) & (fj >= 0), (fj >= 0) & (fi >= 0), (fj >= 0) & (fj >= 0)])
    Hs = torch.cat([Hii, Hij, Hij.transpose(-1, -2), Hjj])
    B = _scatter_sum(Hs[okp].reshape(-1, 36), pairs[okp], P * P).reshape(P, P, 6, 6)
    okv = torch.cat([fi >= 0, fj >= 0])
    v = _scatter_sum(torch.cat([vi, vj])[okv], torch.cat([fi, fj])[okv], P)
    if pose_prior is not None and P:
        B, v = _add_pose_prior(B, v, poses_cw, free, pose_prior)

    # depth diagonal and pose-depth blocks (the depth of an edge is its source frame's); sums over the 2 residual
    # rows of a cell are explicit adds of the two planes
    ki = kidx[ii]
    WJd = W * Jd  # [E, 2, hw]
    Ce = WJd[:, 0] * Jd[:, 0] + WJd[:, 1] * Jd[:, 1]
    we = WJd[:, 0] * r[:, 0] + WJd[:, 1] * r[:, 1]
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
    Ej = Jj[:, :, 0] * WJd[:, None, 0] + Jj[:, :, 1] * WJd[:, None, 1]  # [E, 6, hw]
    Ei = -torch.bmm(AdT, Ej)
    # (pose, depth frame) blocks: Ei and Ej are summed into them separately (concatenating and masking them copied
    # 2 x [E, 6, hw] twice); a block of a fixed pose goes to a spare last row that is dropped
    mi, mj = fi >= 0, fj >= 0
    keys = torch.cat([fi * K + ki, fj * K + ki])
    uniq, inv = torch.unique(keys[torch.cat([mi, mj])], return_inverse=True)
    n = uniq.numel()
    if n:
        slot = torch.full((2 * E_,), n, dtype=torch.long, device=dev)
        slot[torch.cat([mi, mj])] = inv
        Eb = _scatter_sum(Ei.reshape(E_, -1), slot[:E_], n + 1)
        Eb = _scatter_sum(Ej.reshape(E_, -1), slot[E_:], n + 1, out=Eb)[:n].reshape(n, 6, hw)
    else:
        Eb = torch.zeros(0, 6, hw, dtype=dt, device=dev)
    eq = NormalEquations(B=B, v=v, C=C, w=wv, E=Eb, E_pose=uniq // max(K, 1), E_depth=uniq % max(K, 1))
    return eq, free, kframes, fidx, kidx


def _add_pose_prior(B: Tensor, v: Tensor, poses_cw: Tensor, free: Tensor, pose_prior: tuple[Tensor, Tensor]
                    ) -> tuple[Tensor, Tensor]:
    """``B [P, P, 6, 6]`` and ``v [P, 6]`` with the pose prior of :func:`assemble` added on the free poses."""
    prior_cw, info = pose_prior
    L = info[free].to(B.dtype)  # [P, 6, 6]
    e = se3.se3_log(poses_cw[free] @ se3.inverse(prior_cw[free].to(poses_cw.dtype)))  # [P, 6]
    k = torch.arange(free.numel(), device=B.device)
    B = B.clone()
    B[k, k] += L
    return B, v - (L @ e[..., None])[..., 0]


def _scatter_sum(values: Tensor, index: Tensor, n: int, out: Optional[Tensor] = None) -> Tensor:
    """``out[k] = sum of values[index == k]``: ``values [R, ...]``, ``index [R]`` -> ``[n, ...]``; with ``out``
    (``[n, ...]``) the sums are added to it (in place on the CPU).

    On the CPU an ``index_add_`` (sequential, so deterministic; O(R) where the one-hot product is O(n R) and took
    most of a window BA's assembly: BENCHMARKS.md "Speed"); elsewhere a one-hot matrix product (GPU scatters use
    atomics, whose order varies from run to run).
    """
    flat = values.reshape(values.shape[0], -1)
    shape = (n,) + values.shape[1:]
    if values.device.type == "cpu":
        acc = torch.zeros(n, flat.shape[1], dtype=values.dtype, device=values.device) if out is None else out.reshape(n, -1)
        return acc.index_add_(0, index, flat).reshape(shape)
    onehot = (index[None, :] == torch.arange(n, device=index.device)[:, None]).to(values.dtype)
    summed = (onehot @ flat).reshape(shape)
    return summed if out is None else out + summed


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
    EQ = eq.E * Q[eq.E_depth][:, None]  # [M, 6, hw]
    S = Bd
    if eq.E.shape[0]:
        # S = B - sum_k E_k C_k^-1 E_k^T, one matrix product per depth frame k over all the pose blocks that share it
        # (gathering each pair of blocks first copied ~(poses per depth frame)^2 [6, hw] blocks per solve)
        hw = eq.E.shape[2]
        keys, vals = [], []
        for k in torch.unique(eq.E_depth).tolist():
            sel = torch.nonzero(eq.E_depth == k).flatten()
            m = sel.numel()
            G = (EQ[sel].reshape(m * 6, hw) @ eq.E[sel].reshape(m * 6, hw).T).reshape(m, 6, m, 6).permute(0, 2, 1, 3)
            pp = eq.E_pose[sel]
            keys.append((pp[:, None] * P + pp[None, :]).reshape(-1))
            vals.append(G.reshape(m * m, 6, 6))
        S = S - _scatter_sum(torch.cat(vals), torch.cat(keys), P * P).reshape(P, P, 6, 6)
        corr = torch.bmm(EQ, eq.w[eq.E_depth][..., None])[..., 0]  # [M, 6]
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
        etdx = torch.bmm(dx[eq.E_pose][:, None, :], eq.E)[:, 0]  # [M, hw]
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
    pose_prior: Optional[tuple[Tensor, Tensor]] = None,
) -> tuple[Tensor, Tensor]:
    """One damped Gauss-Newton step: returns (dxi [N, 6] left twists, 0 for fixed poses; dd [N, h, w])."""
    N, h, w = disps.shape
    eq, free, kframes, _, _ = assemble(poses_cw, disps, intr, ii, jj, target, weight, fixed, params, disp_prior, eta,
                                       pose_prior)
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
    pose_prior: Optional[tuple[Tensor, Tensor]] = None,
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
        pose_prior: ``(prior_cw [N, 4, 4], info [N, 6, 6])`` Gaussian priors on the poses (:func:`assemble`).
    Returns:
        (poses_cw [N, 4, 4], disps [N, h, w])
    """
    for _ in range(iters):
        dxi, dd = ba_step(poses_cw, disps, intr, ii, jj, target, weight, fixed, params, disp_prior, eta, motion_only,
                          pose_prior)
        poses_cw, disps = apply_step(poses_cw, disps, dxi, dd, params.min_disp)
    return poses_cw, disps
