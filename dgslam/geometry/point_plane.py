"""Frame-to-model point-to-plane alignment (KinectFusion's tracking term), pure torch.

A *model view* is what a map looks like from a camera pose ``T_m`` (camera-to-world): a vertex map ``V [h, w, 3]`` and
a unit normal map ``N [h, w, 3]``, both in the world frame, with a ``valid [h, w]`` mask. It comes from a TSDF raycast
(:mod:`dgslam.mapping.tsdf`) or from a rendered depth map (:func:`model_from_depth`).

The frame's static sensor points ``p [P, 3]`` (camera frame) are moved into the world by the estimate ``T_wc`` and
associated projectively: ``p_w = T_wc p`` is projected into the model view, and the vertex ``q`` and normal ``n`` at the
nearest pixel are its correspondence (dropped when farther than ``max_distance`` or where the view is invalid). The
residual is the point-to-plane distance

    r = n . (T_wc p - q)                                           (metres)

The pose is the project's left twist on the world-to-camera pose, ``T_cw <- exp([v, w]) T_cw``, so to first order
``T_wc p <- T_wc (p - v - w x p)`` and the Jacobian row of a point is ``dr/d[v, w] = -[n_c, p x n_c]`` with
``n_c = R_wc^T n`` (the normal in the current camera frame). Gauss-Newton with Huber weights (quadratic core
``delta``) re-associates every iteration. ``dof: translation`` solves for ``v`` alone (the rotation stays the starting
one: the colour flow's), ``full`` for all six.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Sequence

import torch

from dgslam.geometry.camera import Intrinsics, backproject
from dgslam.geometry.se3 import inverse, orthonormalize, se3_exp

Tensor = torch.Tensor


@dataclass(frozen=True)
class ModelView:
    """A map seen from camera-to-world ``pose [4, 4]`` with ``intr``: world ``vertices [h, w, 3]``, unit world
    ``normals [h, w, 3]``, ``valid [h, w]`` bool."""

    vertices: Tensor
    normals: Tensor
    valid: Tensor
    pose: Tensor
    intr: Intrinsics


@dataclass(frozen=True)
class Alignment:
    """Outcome of :func:`align`: camera-to-world ``pose [4, 4]`` float64; ``iters`` run; ``inliers``: the fraction of
    the frame's pixels associated at the end; ``rmse``: metres, point-to-plane RMS over them; ``start_rmse`` at the
    starting pose; ``hessian [k, k]``: the last Gauss-Newton ``J^T W J`` (k = 3 or 6), per point; ``points``: the
    associations it was taken over."""

    pose: Tensor
    iters: int
    inliers: float
    rmse: float
    start_rmse: float
    hessian: Tensor
    points: int = 0


def normals_from_vertices(V: Tensor, valid: Tensor, max_step: float) -> tuple[Tensor, Tensor]:
    """Unit normals ``[h, w, 3]`` of a vertex map ``V [h, w, 3]`` from central differences (cross product of the
    horizontal and vertical ones) and where they exist ``[h, w]`` (all four neighbours valid, no step longer than
    ``max_step`` metres: no normal across an occlusion edge). The sign is arbitrary (the residual does not care)."""
    h, w = valid.shape
    N = torch.zeros_like(V)
    ok = torch.zeros_like(valid)
    dx = V[1:-1, 2:] - V[1:-1, :-2]
    dy = V[2:, 1:-1] - V[:-2, 1:-1]
    n = torch.cross(dx, dy, dim=-1)
    norm = n.norm(dim=-1)
    inner = (valid[1:-1, 2:] & valid[1:-1, :-2] & valid[2:, 1:-1] & valid[:-2, 1:-1] & valid[1:-1, 1:-1]
             & (dx.norm(dim=-1) < 2 * max_step) & (dy.norm(dim=-1) < 2 * max_step) & (norm > 0))
    N[1:-1, 1:-1] = n / norm.clamp_min(1e-12)[..., None]
    ok[1:-1, 1:-1] = inner
    return N, ok


def model_from_depth(depth: Tensor, valid: Tensor, intr: Intrinsics, pose_c2w: Tensor, max_step: float) -> ModelView:
    """A model view from a depth map (e.g. the Gaussian map's rendered depth) ``[h, w]`` seen from ``pose_c2w``."""
    Vc = backproject(depth, intr)
    Nc, ok = normals_from_vertices(Vc, valid & (depth > 0), max_step)
    P = pose_c2w.to(depth.dtype)
    R, t = P[:3, :3], P[:3, 3]
    return ModelView(Vc @ R.T + t, Nc @ R.T, ok, pose_c2w, intr)


def associate(view: ModelView, pw: Tensor, max_distance: float) -> tuple[Tensor, Tensor, Tensor]:
    """Projective association of world points ``pw [P, 3]``: their vertices ``q [P, 3]``, normals ``n [P, 3]`` and
    ``ok [P]`` (inside the view, valid there, in front of the camera, within ``max_distance`` metres)."""
    intr = view.intr
    Tcw = inverse(view.pose.to(pw.dtype))
    pm = pw @ Tcw[:3, :3].T + Tcw[:3, 3]
    z = pm[:, 2]
    zs = z.clamp_min(1e-6)
    u = torch.round(intr.fx * pm[:, 0] / zs + intr.cx)
    v = torch.round(intr.fy * pm[:, 1] / zs + intr.cy)
    h, w = view.valid.shape
    inside = (z > 1e-6) & (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
    ui = u.clamp(0, w - 1).long()
    vi = v.clamp(0, h - 1).long()
    q = view.vertices[vi, ui]
    n = view.normals[vi, ui]
    ok = inside & view.valid[vi, ui] & ((pw - q).norm(dim=-1) <= max_distance)
    return q, n, ok


def residuals_and_jacobian(view: ModelView, p: Tensor, T_wc: Tensor, max_distance: float
                           ) -> tuple[Tensor, Tensor, Tensor]:
    """Point-to-plane residuals ``r [P]`` of camera-frame points ``p [P, 3]`` at camera-to-world ``T_wc``, their
    Jacobian ``J [P, 6]`` with respect to the left twist ``[v, w]`` of ``T_cw`` (module docstring) and ``ok [P]``."""
    R, t = T_wc[:3, :3], T_wc[:3, 3]
    pw = p @ R.T + t
    q, n, ok = associate(view, pw, max_distance)
    r = ((pw - q) * n).sum(-1)
    nc = n @ R  # R^T n, row-wise
    J = -torch.cat([nc, torch.cross(p, nc, dim=-1)], -1)
    return r, J, ok


def _huber_weights(r: Tensor, delta: float) -> Tensor:
    a = r.abs()
    return torch.where(a <= delta, torch.ones_like(a), delta / a.clamp_min(1e-12))


def align(views: Sequence[ModelView], depth: Tensor, use: Tensor, intr: Intrinsics, pose_c2w: Tensor, iters: int,
          max_distance: float, delta: float, dof: Literal["translation", "full"], min_step: float = 1e-6,
          damping: float = 1e-6) -> Alignment:
    """Align the frame's points (``depth [h, w]`` metres with ``intr``, where ``use [h, w]`` and depth > 0) to the
    model ``views`` (each point is associated in every view, and each association is a residual), from
    camera-to-world ``pose_c2w [4, 4]``: robust Gauss-Newton (module docstring), at most ``iters`` steps, each kept
    only when the mean Huber cost over the associated points does not rise; it stops once every step component is
    below ``min_step``. ``damping``: relative Levenberg-Marquardt diagonal. ``inliers`` counts a pixel once per view
    (divided by the views)."""
    if isinstance(views, ModelView):
        views = [views]
    dt = torch.float64
    p = backproject(depth.to(dt), intr)[use & (depth > 0)]
    T_cw = inverse(pose_c2w.to(dt))
    k = 3 if dof == "translation" else 6
    P = max(1, int(depth.numel()) * len(views))

    def evaluate(Tcw: Tensor):
        rs, Js, n = [], [], 0
        T = inverse(Tcw)
        for view in views:
            r, J, ok = residuals_and_jacobian(view, p, T, max_distance)
            rs.append(r[ok])
            Js.append(J[ok, :k])
            n += int(ok.sum())
        return torch.cat(rs), torch.cat(Js), n

    def cost(r: Tensor) -> float:
        a = r.abs()
        return float(torch.where(a <= delta, 0.5 * a * a, delta * (a - 0.5 * delta)).mean()) if r.numel() else float("inf")

    r, J, n_ok = evaluate(T_cw)
    start_rmse = float(r.pow(2).mean().sqrt()) if r.numel() else float("nan")
    H = torch.zeros(k, k, dtype=dt)
    n_H = 0
    it = 0
    for it in range(iters):
        if r.numel() < 6:
            break
        wgt = _huber_weights(r, delta)
        H, n_H = (J * wgt[:, None]).T @ J / r.numel(), r.numel()
        g = (J * wgt[:, None]).T @ r / r.numel()
        A = H + torch.diag(damping * torch.diagonal(H).clamp_min(1e-12))
        step = -torch.linalg.solve(A, g)
        xi = torch.zeros(6, dtype=dt)
        xi[:k] = step
        T_new = se3_exp(xi) @ T_cw
        r_new, J_new, n_new = evaluate(T_new)
        if r_new.numel() < 6 or cost(r_new) > cost(r) * (1 + 1e-9) + 1e-15:
            break
        T_cw, r, J, n_ok = T_new, r_new, J_new, n_new
        if float(step.abs().max()) < min_step:
            break
    rmse = float(r.pow(2).mean().sqrt()) if r.numel() else float("nan")
    return Alignment(orthonormalize(inverse(T_cw)), it + 1, n_ok / P, rmse, start_rmse, H, n_H)
