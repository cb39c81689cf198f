"""Depth-warp masks (paper section 3.2, eq. (6)) and their combination over a keyframe window.

For keyframe i and an associated keyframe j, every valid pixel p of ``D_i`` is back-projected,
moved by ``T_ji = inv(T_wj) @ T_wi`` (poses are camera-to-world, see :mod:`dgslam.geometry.se3`)
and projected with K into j, giving the warped pixel ``p_ij`` and the warped depth ``z_ij``.
The residual is

    r = D_j(p_ij) - z_ij          (metres; residual="absolute")
    r = (D_j(p_ij) - z_ij) / z_ij  (dimensionless; residual="relative")

Positive r: the point seen at p in i lies *in front of* what j sees along the same ray, so at
p keyframe i sees something that is not there in j: a foreground object that moved. Negative
r: something in j covers the point (an object moved in front of it, or plain occlusion), which
says nothing about pixel p of i being dynamic. ``foreground_only`` therefore marks r > e_th;
otherwise |r| > e_th.

Unit of e_th: the paper gives 0.6 without a unit. The authors' released code thresholds the
difference of depth maps in metres (TUM/BONN depth / 5000), so ``e_th = 0.6`` is metres here
(``residual="absolute"``). That is coarse next to Kinect noise (about 1.2 mm + 1.9 mm (z - 0.4 m)^2,
1.5 cm at 3 m) but it is what makes a single warp robust to pose error at depth edges: only
objects standing well in front of the background are marked, the rest is left to the semantic
prior and to the window. ``residual="relative"`` divides by the warped depth, so one threshold
(``masks.e_th_relative``, default 0.1 = 10 %) means the same at 1 m and at 5 m; it finds objects
closer to the surface behind them than 0.6 m (a box on the floor, a balloon near a wall); the
Kinect noise relative to depth grows with depth, so far surfaces are where it false-alarms first.

The paper's eq. (6) compares ``D_j(p_ij)`` with ``D_i(p_i)``; we compare with the warped depth
``z_ij``, which is the same for a pure rotation-free small motion and correct for large ones.

``D_j`` is read at the nearest pixel (default) or bilinearly over the valid of the four
neighbours (weights renormalised). With ``search_radius`` > 0, D_j is read at every integer
offset within that radius and the residual of smallest magnitude is kept: a static depth edge
misplaced by a pixel of pose or rounding error then finds its own surface and is not marked,
while an object that moved further than the radius still is.

Votes: a pair (i, j) votes on pixel p only where D_i(p) is valid, the warped point is in front
of camera j, the warped pixel lies inside j, and at least one sampled D_j there is valid. A
pixel without a vote is never marked by that pair.

Window (paper eq. (7)): the paper intersects the per-pair *static* masks. A pixel is static
only where every voting pair finds it static, i.e. it is dynamic as soon as ANY voting pair
marks it (``combine="any"``, the default). ``"all"`` intersects the dynamic masks instead
(dynamic only when every voting pair agrees; fewer false alarms, lower recall) and
``"majority"`` needs more than half of the votes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
import torch.nn.functional as F

from dgslam.geometry import se3
from dgslam.geometry.camera import Intrinsics, backproject, project

Tensor = torch.Tensor
Residual = Literal["absolute", "relative"]
Combine = Literal["any", "all", "majority"]
Sampling = Literal["nearest", "bilinear"]


@dataclass
class WarpResult:
    """Outcome of warping keyframe i into a window of keyframes.

    Attributes:
        dynamic: ``[H, W]`` bool, True = dynamic by the depth warp (window combined).
        votes: ``[H, W]`` int, number of window keyframes that could judge the pixel.
        dynamic_votes: ``[H, W]`` int, number of those that marked it dynamic.
        residual: ``[N, H, W]`` float residual per pair (metres or fraction, by ``residual``), NaN without a vote.
    """

    dynamic: Tensor
    votes: Tensor
    dynamic_votes: Tensor
    residual: Tensor


def relative_pose(pose_i: Tensor, poses_j: Tensor) -> Tensor:
    """``T_ji = inv(T_wj) @ T_wi``: camera-i coordinates -> camera-j coordinates.

    Args:
        pose_i: ``[4, 4]`` camera-to-world pose of keyframe i.
        poses_j: ``[N, 4, 4]`` camera-to-world poses of the window keyframes.
    Returns:
        ``[N, 4, 4]``.
    """
    return se3.inverse(poses_j) @ pose_i[None]


def warp_pixels(depth_i: Tensor, T_ji: Tensor, intr: Intrinsics) -> tuple[Tensor, Tensor]:
    """Warp every pixel of keyframe i into each keyframe j (paper eq. (5)).

    Args:
        depth_i: ``[H, W]`` metres, 0 = invalid.
        T_ji: ``[N, 4, 4]`` camera-i -> camera-j.
    Returns:
        (uv ``[N, H, W, 2]`` pixels in j, z ``[N, H, W]`` metres, depth of the warped point in j).
    """
    H, W = depth_i.shape
    pts = backproject(depth_i, intr).reshape(1, H * W, 3)  # [1, HW, 3]
    pts_j = se3.transform_points(T_ji, pts.expand(T_ji.shape[0], -1, -1))  # [N, HW, 3]
    uv, z = project(pts_j, intr)
    return uv.reshape(-1, H, W, 2), z.reshape(-1, H, W)


def _sample_bilinear(depth_j: Tensor, u: Tensor, v: Tensor) -> tuple[Tensor, Tensor]:
    """Bilinear read of ``depth_j [N, H, W]`` at ``u, v [N, H, W]`` over the valid of the four neighbours.

    Returns (depth ``[N, H, W]``, ok ``[N, H, W]`` bool: inside the image and a valid neighbour read).
    """
    N, H, W = depth_j.shape
    flat = depth_j.reshape(N, H * W)
    inside = (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
    u0, v0 = torch.floor(u), torch.floor(v)
    acc = torch.zeros_like(u)
    wsum = torch.zeros_like(u)
    for du in (0, 1):
        for dv in (0, 1):
            uu, vv = u0 + du, v0 + dv
            w = (1 - (u - uu).abs()) * (1 - (v - vv).abs())
            inb = (uu >= 0) & (uu <= W - 1) & (vv >= 0) & (vv <= H - 1)
            idx = (vv.clamp(0, H - 1) * W + uu.clamp(0, W - 1)).long().reshape(N, -1)
            d = torch.gather(flat, 1, idx).reshape(N, H, W)
            w = torch.where(inb & (d > 0), w, torch.zeros_like(w))
            acc = acc + w * d
            wsum = wsum + w
    ok = inside & (wsum > 1e-6)
    d = torch.where(ok, acc / wsum.clamp_min(1e-6), torch.zeros_like(acc))
    return d, ok


def _nearest_search(depths_j: Tensor, u: Tensor, v: Tensor, z: Tensor, base: Tensor, radius: int) -> tuple[Tensor, Tensor]:
    """Nearest read of ``depths_j [N, H, W]`` at ``(u, v) [N, H, W]`` and its integer neighbours within ``radius``.

    The warped pixel is rounded half up, ``floor(u + 0.5)``, and must lie inside j. Among the valid
    neighbours the residual ``D_j - z`` of smallest magnitude is kept (first in row-major offset
    order on ties). Returns (residual ``[N, H, W]``, voted ``[N, H, W]`` bool).
    """
    N, H, W = depths_j.shape
    ui, vi = torch.floor(u + 0.5).long(), torch.floor(v + 0.5).long()
    ok0 = base & (ui >= 0) & (ui <= W - 1) & (vi >= 0) & (vi <= H - 1)
    Wp = W + 2 * radius
    flat = F.pad(depths_j, (radius, radius, radius, radius)).reshape(N, -1)  # 0 = invalid outside the image
    centre = ((vi.clamp(0, H - 1) + radius) * Wp + ui.clamp(0, W - 1) + radius).reshape(N, -1)
    best = torch.zeros_like(z)
    best_abs = torch.full_like(z, float("inf"))
    for dv in range(-radius, radius + 1):  # row-major offset order; strict < keeps the first on ties
        for du in range(-radius, radius + 1):
            d = torch.gather(flat, 1, centre + (dv * Wp + du)).reshape(N, H, W)
            r = d - z
            better = ok0 & (d > 0) & (r.abs() < best_abs)
            best = torch.where(better, r, best)
            best_abs = torch.where(better, r.abs(), best_abs)
    return best, torch.isfinite(best_abs)


def depth_residuals(
    depth_i: Tensor,
    depths_j: Tensor,
    T_ji: Tensor,
    intr: Intrinsics,
    residual: Residual = "absolute",
    sampling: Sampling = "nearest",
    search_radius: int = 0,
) -> tuple[Tensor, Tensor]:
    """Depth residual of every pixel of i against each window keyframe j (paper eq. (6)).

    Args:
        depth_i: ``[H, W]`` metres, 0 = invalid.
        depths_j: ``[N, H, W]`` metres, 0 = invalid.
        T_ji: ``[N, 4, 4]`` camera-i -> camera-j.
        residual: "absolute" (metres) or "relative" (fraction of the warped depth).
        sampling: "nearest" or "bilinear" read of D_j.
        search_radius: pixels; keep the smallest-magnitude residual over offsets within it.
    Returns:
        (residual ``[N, H, W]`` (0 where no vote), voted ``[N, H, W]`` bool).
    """
    if depths_j.dim() != 3 or depths_j.shape[1:] != depth_i.shape:
        raise ValueError(f"depths_j must be [N, {depth_i.shape[0]}, {depth_i.shape[1]}], got {list(depths_j.shape)}")
    if residual not in ("absolute", "relative"):
        raise ValueError(f"masks.residual = {residual!r}: expected 'absolute' or 'relative'")
    uv, z = warp_pixels(depth_i, T_ji, intr)
    u, v = uv[..., 0], uv[..., 1]
    N, H, W = depths_j.shape
    base = (depth_i > 0)[None] & (z > 1e-6)
    r_ = int(search_radius)
    if sampling == "nearest":
        best, voted = _nearest_search(depths_j, u, v, z, base, r_)
    elif sampling == "bilinear":
        # the warped point itself must land inside j, else the pair has nothing to say
        inside = (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
        best = torch.full_like(z, float("inf"))
        voted = torch.zeros_like(base)
        for dv in range(-r_, r_ + 1):
            for du in range(-r_, r_ + 1):
                d, ok = _sample_bilinear(depths_j, u + du, v + dv)
                r = d - z
                ok = ok & base & inside
                better = ok & (r.abs() < best.abs())
                best = torch.where(better, r, best)
                voted = voted | ok
    else:
        raise ValueError(f"masks.sampling = {sampling!r}: expected 'nearest' or 'bilinear'")
    res = torch.where(voted, best, torch.zeros_like(best))
    if residual == "relative":
        res = torch.where(voted, res / z.clamp_min(1e-6), res)
    return res, voted


def pair_dynamic(res: Tensor, voted: Tensor, threshold: float, foreground_only: bool = True) -> Tensor:
    """Per-pair depth-warp dynamic mask ``[N, H, W]`` bool (True = dynamic), only where voted."""
    hit = res > threshold if foreground_only else res.abs() > threshold
    return hit & voted


def combine_window(dynamic: Tensor, voted: Tensor, combine: Combine = "any") -> tuple[Tensor, Tensor, Tensor]:
    """Combine per-pair masks ``[N, H, W]`` over the window (paper eq. (7)).

    ``any``: static only where every voting pair says static (intersection of static masks).
    ``all``: dynamic only where every voting pair says dynamic (intersection of dynamic masks).
    ``majority``: dynamic where more than half of the voting pairs say dynamic.
    A pixel no pair voted on is static.

    Returns:
        (dynamic ``[H, W]`` bool, votes ``[H, W]`` int, dynamic_votes ``[H, W]`` int).
    """
    votes = voted.sum(0)
    dyn_votes = (dynamic & voted).sum(0)
    if combine == "any":
        out = dyn_votes > 0
    elif combine == "all":
        out = (votes > 0) & (dyn_votes == votes)
    elif combine == "majority":
        out = 2 * dyn_votes > votes
    else:
        raise ValueError(f"masks.combine = {combine!r}: expected 'any', 'all' or 'majority'")
    return out, votes, dyn_votes


def depth_warp_mask(
    depth_i: Tensor,
    pose_i: Tensor,
    depths_j: Tensor,
    poses_j: Tensor,
    intr: Intrinsics,
    *,
    e_th: float = 0.6,
    residual: Residual = "absolute",
    foreground_only: bool = True,
    combine: Combine = "any",
    sampling: Sampling = "nearest",
    search_radius: int = 0,
) -> WarpResult:
    """Depth-warp mask of keyframe i over its window (paper eqs. (5)-(7), without the semantic union).

    Args:
        depth_i: ``[H, W]`` metres, 0 = invalid.
        pose_i: ``[4, 4]`` camera-to-world.
        depths_j: ``[N, H, W]`` metres of the window keyframes (N may be 0).
        poses_j: ``[N, 4, 4]`` camera-to-world.
        e_th: threshold in the unit of ``residual`` (metres, or fraction of depth).
    Returns:
        :class:`WarpResult`.

    Example::

        res = depth_warp_mask(D_i, T_wi, torch.stack([D_j]), torch.stack([T_wj]), intr, e_th=0.6)
        res.dynamic  # [H, W] bool
    """
    H, W = depth_i.shape
    if depths_j.shape[0] == 0:
        zi = torch.zeros((H, W), dtype=torch.long, device=depth_i.device)
        return WarpResult(
            torch.zeros((H, W), dtype=torch.bool, device=depth_i.device), zi, zi.clone(), depth_i.new_zeros((0, H, W))
        )
    T_ji = relative_pose(pose_i.double(), poses_j.double()).to(depth_i.dtype)  # compose in float64
    res, voted = depth_residuals(depth_i, depths_j, T_ji, intr, residual, sampling, search_radius)
    dyn = pair_dynamic(res, voted, e_th, foreground_only)
    out, votes, dyn_votes = combine_window(dyn, voted, combine)
    return WarpResult(out, votes, dyn_votes, torch.where(voted, res, torch.full_like(res, float("nan"))))


def depth_warp_mask_reference(
    depth_i: Tensor,
    pose_i: Tensor,
    depths_j: Tensor,
    poses_j: Tensor,
    intr: Intrinsics,
    *,
    e_th: float = 0.6,
    residual: Residual = "absolute",
    foreground_only: bool = True,
    combine: Combine = "any",
    sampling: Sampling = "nearest",
    search_radius: int = 0,
) -> Tensor:
    """Slow per-pixel twin of :func:`depth_warp_mask` (plain Python loops, float64); ``[H, W]`` bool.

    For tests on small images only.
    """
    H, W = depth_i.shape
    Di = depth_i.double().cpu().numpy()
    Djs = [d.double().cpu().numpy() for d in depths_j]
    out = torch.zeros((H, W), dtype=torch.bool)
    Tji = [np.linalg.inv(pj.double().cpu().numpy()) @ pose_i.double().cpu().numpy() for pj in poses_j]

    def read(Dj, uf, vf):
        if sampling == "nearest":
            ui, vi = math.floor(uf + 0.5), math.floor(vf + 0.5)  # half up
            if 0 <= ui < W and 0 <= vi < H and Dj[vi, ui] > 0:
                return float(Dj[vi, ui])
            return None
        if not (0 <= uf <= W - 1 and 0 <= vf <= H - 1):
            return None
        u0, v0 = math.floor(uf), math.floor(vf)
        acc = ws = 0.0
        for uu in (u0, u0 + 1):
            for vv in (v0, v0 + 1):
                if 0 <= uu < W and 0 <= vv < H and Dj[vv, uu] > 0:
                    w = (1 - abs(uf - uu)) * (1 - abs(vf - vv))
                    acc += w * float(Dj[vv, uu])
                    ws += w
        return acc / ws if ws > 1e-6 else None

    for y in range(H):
        for x in range(W):
            d = float(Di[y, x])
            if d <= 0:
                continue
            p = np.array([(x - intr.cx) / intr.fx * d, (y - intr.cy) / intr.fy * d, d, 1.0])
            n_votes = n_dyn = 0
            for T, Dj in zip(Tji, Djs):
                q = T @ p
                z = float(q[2])
                if z <= 1e-6:
                    continue
                uf = intr.fx * float(q[0]) / z + intr.cx
                vf = intr.fy * float(q[1]) / z + intr.cy
                if sampling == "nearest":
                    ur, vr = math.floor(uf + 0.5), math.floor(vf + 0.5)
                    if not (0 <= ur <= W - 1 and 0 <= vr <= H - 1):
                        continue
                elif not (0 <= uf <= W - 1 and 0 <= vf <= H - 1):
                    continue
                best = None
                for dv in range(-search_radius, search_radius + 1):
                    for du in range(-search_radius, search_radius + 1):
                        dj = read(Dj, uf + du, vf + dv)
                        if dj is None:
                            continue
                        r = dj - z
                        if best is None or abs(r) < abs(best):
                            best = r
                if best is None:
                    continue
                if residual == "relative":
                    best = best / z
                n_votes += 1
                hit = best > e_th if foreground_only else abs(best) > e_th
                n_dyn += int(hit)
            if combine == "any":
                out[y, x] = n_dyn > 0
            elif combine == "all":
                out[y, x] = n_votes > 0 and n_dyn == n_votes
            else:
                out[y, x] = 2 * n_dyn > n_votes
    return out
