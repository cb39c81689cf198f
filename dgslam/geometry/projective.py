"""Projective operations of the dense front end, with their analytic Jacobians.

Parametrisation (as in DROID-SLAM's ``geom/projective_ops.py``, written anew here):

* A pixel ``p = (u, v)`` of frame i with inverse depth ``d`` (1/metres) is the homogeneous
  point ``X = [x, y, 1, d]`` with ``x = (u - cx) / fx``, ``y = (v - cy) / fy``; it equals the
  camera point ``[x, y, 1] / d`` up to the (positive) scale ``d``.
* Poses inside the bundle adjustment are WORLD-TO-CAMERA ``G_i = T_cw`` (the inverse of the
  project's camera-to-world trajectories, see :mod:`dgslam.geometry.se3`), perturbed on the
  left, ``G <- exp(xi) @ G``: a perturbation in the camera frame.
* The relative pose of edge (i -> j) is ``G_ij = G_j @ G_i^-1``: it maps points of camera i
  into camera j.

Jacobians follow from the left perturbation: ``d(exp(xi) X)/dxi`` at 0 is
``[[d I, -hat(P)], [0, 0]]`` for ``X = [P, d]``; for the source pose
``G_ij(xi_i) = exp(-Ad(G_ij) xi_i) G_ij``, so ``J_i = -J_j Ad(G_ij)``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import torch

from dgslam.geometry import se3
from dgslam.geometry.camera import Intrinsics

Tensor = torch.Tensor


def cell_grid(h: int, w: int, dtype=torch.float32, device=None) -> Tensor:
    """Pixel coordinates of an ``h x w`` grid: ``[h, w, 2]`` as (u, v), pixel centres at integers."""
    v, u = torch.meshgrid(
        torch.arange(h, dtype=dtype, device=device), torch.arange(w, dtype=dtype, device=device), indexing="ij"
    )
    return torch.stack([u, v], -1)


def action_jacobian(points: Tensor) -> Tensor:
    """d(exp(xi) x)/d xi at xi = 0 for 3D points ``[..., 3]`` -> ``[..., 3, 6]`` = ``[I, -hat(x)]``."""
    eye = torch.eye(3, dtype=points.dtype, device=points.device).expand(points.shape[:-1] + (3, 3))
    return torch.cat([eye, -se3.hat(points)], -1)


def action_jacobian_homogeneous(X: Tensor) -> Tensor:
    """d(exp(xi) X)/d xi at 0 for homogeneous points ``X = [P, s]`` ``[..., 4]`` -> ``[..., 4, 6]``."""
    P, s = X[..., :3], X[..., 3]
    eye = torch.eye(3, dtype=X.dtype, device=X.device).expand(X.shape[:-1] + (3, 3))
    top = torch.cat([s[..., None, None] * eye, -se3.hat(P)], -1)
    bottom = torch.zeros(X.shape[:-1] + (1, 6), dtype=X.dtype, device=X.device)
    return torch.cat([top, bottom], -2)


def backproject_inverse_depth(coords: Tensor, disp: Tensor, intr: Intrinsics) -> Tensor:
    """Pixels ``[..., 2]`` (u, v) and inverse depth ``[...]`` (1/m) -> homogeneous ``[..., 4]`` = [x, y, 1, d]."""
    x = (coords[..., 0] - intr.cx) / intr.fx
    y = (coords[..., 1] - intr.cy) / intr.fy
    return torch.stack([x, y, torch.ones_like(x), disp], -1)


def backproject_inverse_depth_jacobian(disp: Tensor) -> Tensor:
    """d X / d d of :func:`backproject_inverse_depth`: ``[...]`` -> ``[..., 4]`` (= e_4)."""
    J = torch.zeros(disp.shape + (4,), dtype=disp.dtype, device=disp.device)
    J[..., 3] = 1
    return J


def project_homogeneous(X: Tensor, intr: Intrinsics, eps: float = 1e-6) -> Tensor:
    """Homogeneous ``[..., 4]`` -> pixels ``[..., 2]`` (the 4th entry does not matter)."""
    Z = X[..., 2]
    Zs = torch.where(Z.abs() < eps, torch.full_like(Z, eps), Z)
    u = intr.fx * X[..., 0] / Zs + intr.cx
    v = intr.fy * X[..., 1] / Zs + intr.cy
    return torch.stack([u, v], -1)


def project_homogeneous_jacobian(X: Tensor, intr: Intrinsics, eps: float = 1e-6) -> Tensor:
    """d(u, v)/dX of :func:`project_homogeneous`: ``[..., 4] -> [..., 2, 4]``."""
    Xx, Xy, Z = X[..., 0], X[..., 1], X[..., 2]
    Zs = torch.where(Z.abs() < eps, torch.full_like(Z, eps), Z)
    iz = 1.0 / Zs
    zero = torch.zeros_like(Z)
    ru = torch.stack([intr.fx * iz, zero, -intr.fx * Xx * iz * iz, zero], -1)
    rv = torch.stack([zero, intr.fy * iz, -intr.fy * Xy * iz * iz, zero], -1)
    return torch.stack([ru, rv], -2)


def relative_poses(poses_cw: Tensor, ii: Tensor, jj: Tensor) -> Tensor:
    """``G_ij = G_j G_i^-1`` for edges: poses ``[N, 4, 4]`` world-to-camera, ``ii, jj [E]`` -> ``[E, 4, 4]``."""
    return poses_cw[jj] @ se3.inverse(poses_cw[ii])


@dataclass
class Reprojection:
    """Induced correspondences of E edges on an ``h x w`` grid (and optionally their Jacobians).

    coords: [E, h, w, 2] where the cells of frame ii[e] land in frame jj[e] (pixels of the grid)
    valid: [E, h, w] bool, the point is at least ``min_depth`` in front of both cameras
    depth_j: [E, h, w] metres, depth of the point in camera jj[e]
    Ji: [E, h, w, 2, 6] d coords / d xi_i (left twist of world-to-camera pose ii[e])
    Jj: [E, h, w, 2, 6] d coords / d xi_j
    Jd: [E, h, w, 2] d coords / d disp_i (inverse depth of the source cell, 1/m)

    With ``planar=True`` (:func:`reproject`) Jj is ``[E, 6, 2, h*w]`` (twist component, row u/v, cell) and Jd
    ``[E, 2, h*w]``: the layout the bundle adjustment multiplies without copies; Ji is not formed.
    """

    coords: Tensor
    valid: Tensor
    depth_j: Tensor
    Ji: Optional[Tensor] = None
    Jj: Optional[Tensor] = None
    Jd: Optional[Tensor] = None
    Ad: Optional[Tensor] = None  # [E, 6, 6] adjoint of G_ij (Ji = -Jj Ad, per cell)


def reproject(
    poses_cw: Tensor,
    disps: Tensor,
    intr: Intrinsics,
    ii: Tensor,
    jj: Tensor,
    jacobians: bool = False,
    min_depth: float = 0.1,
    source_jacobian: bool = True,
    planar: bool = False,
) -> Reprojection:
    """Flow induced by poses and inverse depths: ``Pi(G_ij o Pi^-1(p_i, d_i))`` for every cell.

    Args:
        poses_cw: [N, 4, 4] world-to-camera poses.
        disps: [N, h, w] inverse depths (1/m) of the grid cells.
        intr: intrinsics of the ``h x w`` grid.
        ii, jj: [E] long, source and target frame of each edge (indices into poses/disps).
        jacobians: also return Ji, Jj, Jd (and Ad).
        min_depth: metres; closer points (in either camera) are not valid.
        source_jacobian: with ``jacobians``, also form Ji ``[E, h, w, 2, 6]`` (False: Ji is None; it is ``-Jj Ad``).
        planar: with ``jacobians``, Jj and Jd in the planar layout (see :class:`Reprojection`; Ji is then None).
    """
    N, h, w = disps.shape
    grid = cell_grid(h, w, disps.dtype, disps.device)
    Gij = relative_poses(poses_cw, ii, jj)  # [E, 4, 4]
    X = backproject_inverse_depth(grid.expand(ii.shape[0], h, w, 2), disps[ii], intr)  # [E, h, w, 4]
    Xj = _transform(Gij, X)
    coords = project_homogeneous(Xj, intr)
    d = X[..., 3]
    # the camera-j depth of the point is Xj_z / d (d > 0); valid when both depths exceed min_depth
    dz = torch.where(d > 0, d, torch.ones_like(d))
    depth_j = Xj[..., 2] / dz
    valid = (d > 0) & (depth_j > min_depth) & (1.0 / dz > min_depth)
    out = Reprojection(coords=coords, valid=valid, depth_j=depth_j)
    if jacobians:
        if planar:
            out.Jj, out.Jd, out.Ad = _reprojection_jacobians_planar(Xj, Gij, intr)
        else:
            out.Ji, out.Jj, out.Jd, out.Ad = _reprojection_jacobians(Xj, Gij, intr, source=source_jacobian)
    return out


def _transform(G: Tensor, X: Tensor) -> Tensor:
    """``G [E, 4, 4]`` applied to the homogeneous points ``X [E, h, w, 4]`` of each edge (one batched product; the
    equivalent einsum took 2.5x as long on the CPU)."""
    E_ = X.shape[0]
    return torch.bmm(X.reshape(E_, -1, 4), G.transpose(1, 2)).reshape(X.shape)


def _reprojection_jacobians(Xj: Tensor, Gij: Tensor, intr: Intrinsics, eps: float = 1e-6, source: bool = True
                            ) -> tuple[Optional[Tensor], Tensor, Tensor, Tensor]:
    """Ji (None unless ``source``), Jj ``[E, h, w, 2, 6]``, Jd ``[E, h, w, 2]`` and Ad ``[E, 6, 6]`` of :func:`reproject` at ``Xj [E, h, w, 4]`` (camera-j
    homogeneous points) in closed form (the entries of :func:`_reprojection_jacobians_planar`, cell-major here):
    ``Jj = d pi / d X . [d I, -hat(P)]`` written out (as
    :func:`project_homogeneous_jacobian` times :func:`action_jacobian_homogeneous`, which the tests compare it with),
    ``Ji = -Jj Ad(G_ij)`` as one matrix product per edge, ``Jd = d pi / d X . G_ij[:, 3]``."""
    E_, h, w, _ = Xj.shape
    Jp, Jdp, Ad = _reprojection_jacobians_planar(Xj, Gij, intr, eps)  # the entries, written once
    Jj = Jp.reshape(E_, 6, 2, h, w).permute(0, 3, 4, 2, 1).contiguous()  # [E, h, w, 2, 6]
    Jd = Jdp.reshape(E_, 2, h, w).permute(0, 2, 3, 1).contiguous()  # [E, h, w, 2]
    Ji = -torch.bmm(Jj.reshape(E_, -1, 6), Ad).reshape(Jj.shape) if source else None
    return Ji, Jj, Jd, Ad


def _reprojection_jacobians_planar(Xj: Tensor, Gij: Tensor, intr: Intrinsics, eps: float = 1e-6
                                   ) -> tuple[Tensor, Tensor, Tensor]:
    """:func:`_reprojection_jacobians`' Jj, Jd and Ad with Jj ``[E, 6, 2, h*w]`` and Jd ``[E, 2, h*w]``: each entry
    is written as one contiguous plane of cells (stacking along the last axis interleaves 12 values per cell, a
    strided write that cost more than the arithmetic)."""
    E_ = Xj.shape[0]
    X, Y, Z, d = Xj.reshape(E_, -1, 4).unbind(-1)  # [E, hw] each
    Zs = torch.where(Z.abs() < eps, torch.full_like(Z, eps), Z)
    iz = 1.0 / Zs
    x, y = X * iz, Y * iz
    fx, fy = intr.fx, intr.fy
    zero = torch.zeros_like(X)
    diz = d * iz
    xy = x * y
    # per twist component k: (row u, row v), the same entries as _reprojection_jacobians' ru, rv
    Jj = torch.stack([fx * diz, zero,
                      zero, fy * diz,
                      -fx * x * diz, -fy * y * diz,
                      -fx * xy, -fy * (1 + y * y),
                      fx * (1 + x * x), fy * xy,
                      -fx * y, fy * x], 1).reshape(E_, 6, 2, -1)
    Ad = se3.adjoint(Gij)
    t = Gij[:, :3, 3]
    tx, ty, tz = (t[:, k, None] for k in range(3))
    Jd = torch.stack([fx * iz * (tx - x * tz), fy * iz * (ty - y * tz)], 1)  # [E, 2, hw]
    return Jj, Jd, Ad


def frame_distance(
    poses_cw: Tensor,
    disps: Tensor,
    intr: Intrinsics,
    ii: Tensor,
    jj: Tensor,
    beta: float,
    min_depth: float = 0.1,
) -> Tensor:
    """DROID's flow distance between frames: mean induced flow magnitude (grid pixels).

    ``beta * |flow(full motion)| + (1 - beta) * |flow(translation only)|``, averaged over the
    valid cells of frame ii[e]; ``inf`` where no cell is valid. ``[E]``.
    """
    N, h, w = disps.shape
    grid = cell_grid(h, w, disps.dtype, disps.device)
    full = reproject(poses_cw, disps, intr, ii, jj, min_depth=min_depth)
    Gij = relative_poses(poses_cw, ii, jj)
    Gt = Gij.clone()
    Gt[:, :3, :3] = torch.eye(3, dtype=Gij.dtype, device=Gij.device)
    X = backproject_inverse_depth(grid.expand(ii.shape[0], h, w, 2), disps[ii], intr)
    Xt = _transform(Gt, X)
    ct = project_homogeneous(Xt, intr)
    ft = (ct - grid).norm(dim=-1)
    ff = (full.coords - grid).norm(dim=-1)
    m = full.valid & (Xt[..., 2] > 0)
    dist = beta * ff + (1 - beta) * ft
    cnt = m.sum((1, 2))
    mean = (dist * m).sum((1, 2)) / cnt.clamp_min(1)
    return torch.where(cnt > 0, mean, torch.full_like(mean, float("inf")))
