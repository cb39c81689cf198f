"""The training forward pass: the update operator and the dense BA unrolled over a clip, as DROID trains.

For a clip of N frames: features of every frame; edges ``(i, j)`` for ``0 < |i - j| <= edge_radius``; the poses
start at the first frame's ground truth for frame 0 (fixed: the gauge; RGB-D depth fixes the scale) and at frame 0's
pose for the others (no motion known), or where the item's ``start_poses`` say (``data.start_near_truth``); the
inverse depths start at the sensor's (the RGB-D prior of the front end). Each of ``iters`` updates: the induced
coordinates of the current estimate (detached, as DROID), the correlation lookup, one GRU step (target = coords +
delta, confidence weight, damping eta), then ``ba_iters`` steps of the differentiable dense BA
(``dgslam/frontend/ba.py``) on the targets and weights. Gradients flow from the poses and
depths of every iteration back through the BA into the targets, weights and damping.
"""
from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import Optional

import torch

from dgslam.frontend.ba import BAParams, dense_ba
from dgslam.frontend.operators.droid import MOTION_CLAMP
from dgslam.frontend.network.corr import CorrPyramid
from dgslam.geometry.camera import Intrinsics
from dgslam.geometry.projective import cell_grid, reproject

Tensor = torch.Tensor


@dataclass
class UnrollConfig:
    iters: int = 8  # update iterations per clip (DROID trains with 15)
    ba_iters: int = 2  # BA steps after each update
    edge_radius: int = 3  # edges (i, j) with 0 < |i - j| <= this
    prior_weight: float = 0.1  # RGB-D inverse-depth prior of the BA (frontend.depth_prior_weight's role)
    min_depth: float = 0.1  # metres: the BA's nearest valid reprojection


@dataclass
class Unrolled:
    """Per iteration: targets / weights ``[E, h, w, 2]``, coords after BA ``[E, h, w, 2]``, poses ``[N, 4, 4]``
    world-to-camera, disps ``[N, h, w]``; the edges and the grid intrinsics; the level-0 correlation volume."""

    ii: Tensor
    jj: Tensor
    gintr: Intrinsics
    targets: list[Tensor]
    weights: list[Tensor]
    coords: list[Tensor]
    poses: list[Tensor]
    disps: list[Tensor]
    corr: Optional[Tensor] = None  # [E, h*w, h*w] all-pairs correlation of the edges' feature maps (the match loss)


def clip_edges(n: int, radius: int, device=None) -> tuple[Tensor, Tensor]:
    ii, jj = [], []
    for i in range(n):
        for j in range(n):
            if i != j and abs(i - j) <= radius:
                ii.append(i)
                jj.append(j)
    return torch.tensor(ii, device=device), torch.tensor(jj, device=device)


def grid_inverse_depth(depths: Tensor, h: int, w: int) -> Tensor:
    """Sensor inverse depth at the grid's cell centres (pixel ``8k + 4``): ``[N, H, W] -> [N, h, w]`` (0 = none)."""
    d = depths[:, 4::8, 4::8][:, :h, :w]
    return torch.where(d > 0, 1.0 / d.clamp_min(1e-6), torch.zeros_like(d))


def unroll(net, clip: dict, cfg: UnrollConfig, device: torch.device, amp: bool = False) -> Unrolled:
    """Run ``cfg.iters`` updates + BA on ``clip`` (:class:`dgslam.train.data.ClipDataset` item) with ``net``.

    ``amp``: the network (not the BA, which stays float64) under bfloat16 autocast on CUDA.
    """
    def net_ctx():
        return torch.autocast("cuda", dtype=torch.bfloat16) if (amp and device.type == "cuda") else contextlib.nullcontext()

    images = clip["images"].to(device)
    N, _, H, W = images.shape
    h, w = H // 8, W // 8
    fx, fy, cx, cy = (float(x) for x in clip["intrinsics"])
    gintr = Intrinsics(fx, fy, cx, cy, W, H).scaled(w, h)
    with net_ctx():
        fmap, hidden0, inp = net.extract_features(images)
    fmap, hidden0, inp = fmap.float(), hidden0.float(), inp.float()
    ii, jj = clip_edges(N, cfg.edge_radius, device)
    size = net.size
    pyr = CorrPyramid(fmap[ii], fmap[jj], size.corr_levels, size.corr_radius)
    hidden, inp_e = hidden0[ii], inp[ii]
    prior = grid_inverse_depth(clip["depths"].to(device).double(), h, w)
    fill = prior[prior > 0].mean() if (prior > 0).any() else torch.tensor(0.5, dtype=prior.dtype, device=device)
    disps = torch.where(prior > 0, prior, fill)
    if "start_poses" in clip:  # world-to-camera from the item's start (identity motion, or near the truth)
        poses = torch.linalg.inv(clip["start_poses"].to(device).double())
    else:
        poses = torch.linalg.inv(clip["poses"][0].to(device).double())[None].repeat(N, 1, 1)
    fixed = torch.zeros(N, dtype=torch.bool, device=device)
    fixed[0] = True
    params = BAParams(prior_weight=cfg.prior_weight, min_depth=cfg.min_depth)
    grid = cell_grid(h, w, torch.float32, device)
    target = None  # the last target; it starts at the first induced coords (below)
    out = Unrolled(ii, jj, gintr, [], [], [], [], [], corr=pyr.levels[0].reshape(len(ii), h * w, h * w))
    for _ in range(cfg.iters):
        poses, disps = poses.detach(), disps.detach()
        coords = reproject(poses, disps, gintr, ii, jj, min_depth=cfg.min_depth).coords.float()
        coords = torch.where(torch.isfinite(coords).all(-1, keepdim=True), coords, grid).detach()
        if target is None:  # as the front end's new edges (DroidUpdate) and DROID's training: whatever the start,
            target = coords  # the first motion feature's residual half is zero
        corr = pyr(coords)
        motion = torch.cat([coords - grid, target.detach() - coords], -1).permute(0, 3, 1, 2)
        motion = motion.clamp(-MOTION_CLAMP, MOTION_CLAMP)
        with net_ctx():
            hidden, delta, weight, eta_u, _, uniq = net.update(hidden, inp_e, corr, motion, ii)
        hidden, delta, weight, eta_u = hidden.float(), delta.float(), weight.float(), eta_u.float()
        target = coords + delta
        eta = torch.zeros(N, h, w, dtype=torch.float64, device=device).index_put((uniq,), eta_u.double())
        poses, disps = dense_ba(poses, disps, gintr, ii, jj, target.double(), weight.double(), fixed, params,
                                iters=cfg.ba_iters, disp_prior=prior, eta=eta)
        after = reproject(poses, disps, gintr, ii, jj, min_depth=cfg.min_depth).coords
        out.targets.append(target)
        out.weights.append(weight)
        out.coords.append(after)
        out.poses.append(poses)
        out.disps.append(disps)
    return out
