"""The slow, obviously-correct twin of :func:`dgslam.frontend.ba.ba_step` (autograd Jacobian, dense solve): the
reference the Schur-complement solver is tested against (``tests/test_ba.py``)."""
from __future__ import annotations

from typing import Optional

import torch

from dgslam.frontend.ba import BAParams
from dgslam.geometry import se3
from dgslam.geometry.camera import Intrinsics
from dgslam.geometry.projective import reproject

Tensor = torch.Tensor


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
    pose_prior: Optional[tuple[Tensor, Tensor]] = None,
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
    if pose_prior is not None:  # each free pose's 6 x 6 block and gradient, one at a time
        prior_cw, info = pose_prior
        for p, n in enumerate(free.tolist()):
            e = se3.se3_log(poses_cw[n] @ se3.inverse(prior_cw[n].to(dt)))
            s = slice(6 * p, 6 * p + 6)
            H[s, s] += info[n].to(dt)
            g[s] -= info[n].to(dt) @ e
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
