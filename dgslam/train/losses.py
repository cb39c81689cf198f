"""The training losses of the update operator (DROID's three, plus the dynamic-scene one), over an unrolled clip.

With iteration ``k`` of ``K`` weighted ``gamma^(K - 1 - k)`` (later iterations count more, as DROID):

* **flow**: end-point error of the GRU's grid targets against the ground-truth induced flow
  (``dgslam/train/ground_truth.py``) over valid static cells;
* **residual**: the end-point distance between the targets and the coordinates the BA's poses and depths induce,
  over valid static cells (the targets should be reachable by a rigid camera motion);
* **pose**: geodesic error of every edge's relative pose after the BA against the ground truth, translation (m) plus
  ``rotation_weight`` x rotation (rad);
* **weight**: ``-log(1 - w)`` of the confidence on cells of moving objects (their motion is not the camera's: they
  should get no weight), averaged over those cells; none in static scenes;
* **confidence**: ``-log(w)`` on valid static cells whose target is within ``confidence_px`` of the ground truth
  (those the BA should trust). Without it the weight term alone can push every confidence towards 0 (a shared
  bias is the cheapest way to silence dynamic cells early in training), which starves the BA; measured in
  ``configs/train/tiny.yaml`` runs: static confidence 0.006 after 40 steps without it.

* **match** (not in DROID): cross-entropy of each valid static cell's row of the level-0 correlation volume
  (divided by ``match_temperature``) against the cell its ground truth lands in, once per clip. It trains the
  feature encoder to make the correlation peak at the true match directly, instead of only through the GRU; without
  it the small networks trained here learnt no correspondence in 3,000 CPU steps (their EPE stayed at the
  zero-motion EPE; BENCHMARKS.md, "Why the first trained models predicted no motion").

Each term's weight is a config key (:class:`LossConfig`).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import torch

from dgslam.geometry import se3
from dgslam.geometry.camera import Intrinsics
from dgslam.geometry.projective import cell_grid
from dgslam.train.ground_truth import grid_flow
from dgslam.train.unroll import Unrolled

Tensor = torch.Tensor


@dataclass
class LossConfig:
    gamma: float = 0.9  # iteration k of K weighs gamma^(K-1-k)
    flow: float = 1.0  # weight of the flow loss (grid px)
    residual: float = 0.1  # weight of the residual loss (grid px)
    pose: float = 10.0  # weight of the pose loss (m + rotation_weight * rad)
    rotation_weight: float = 1.0  # radians against metres in the pose loss
    weight: float = 1.0  # weight of the dynamic-confidence loss (-log(1 - w) on moving objects' cells)
    confidence: float = 0.1  # weight of the static-confidence loss (-log(w) on valid static cells with a right target)
    confidence_px: float = 1.0  # grid px: a target this close to the ground truth counts as right
    occlusion_tol: float = 0.05  # relative depth difference of the ground truth's occlusion test
    match: float = 0.0  # weight of the match loss (cross-entropy of the correlation volume at the true cell); 0 = off (DROID)
    match_temperature: float = 1.0  # the correlation values (feature dot products / 16) are divided by this in the match loss


@dataclass
class Targets:
    """Ground truth of a clip's edges: grid coords ``[E, h, w, 2]``, valid (static, seen) ``[E, h, w]``, dynamic
    ``[E, h, w]`` (source cell on a moving object), relative poses ``[E, 4, 4]`` (camera i -> camera j)."""

    coords: Tensor
    valid: Tensor
    dynamic: Tensor
    rel: Tensor


def clip_targets(clip: dict, un: Unrolled, occlusion_tol: float) -> Targets:
    dev = un.ii.device
    poses, depths, dyn = clip["poses"].to(dev), clip["depths"].to(dev), clip["dynamic"].to(dev)
    N, H, W = depths.shape
    fx, fy, cx, cy = (float(x) for x in clip["intrinsics"])
    intr = Intrinsics(fx, fy, cx, cy, W, H)
    cs, vs, ds, rs = [], [], [], []
    for i, j in zip(un.ii.tolist(), un.jj.tolist()):
        c, v, d = grid_flow(depths[i], poses[i], poses[j], intr, depth_j=depths[j], dynamic_i=dyn[i],
                            occlusion_tol=occlusion_tol)
        cs.append(c)
        vs.append(v)
        ds.append(d)
        rs.append(torch.linalg.inv(poses[j]) @ poses[i])
    return Targets(torch.stack(cs), torch.stack(vs), torch.stack(ds), torch.stack(rs))


def _mean(x: Tensor, m: Tensor) -> Tensor:
    m = m.to(x.dtype)
    return (x * m).sum() / m.sum().clamp_min(1.0)


def pose_errors(un_poses: Tensor, ii: Tensor, jj: Tensor, rel_gt: Tensor) -> tuple[Tensor, Tensor]:
    """Per edge (translation m, rotation rad) of the estimated relative pose ``P_j P_i^-1`` against ``rel_gt``."""
    G = un_poses[jj] @ torch.linalg.inv(un_poses[ii])
    xi = se3.se3_log(torch.linalg.inv(rel_gt.to(G.dtype)) @ G)
    return xi[:, :3].norm(dim=-1), xi[:, 3:].norm(dim=-1)


def _match_loss(un: Unrolled, tg: Targets, temperature: float) -> tuple[Optional[Tensor], float]:
    """(cross-entropy over the valid static cells whose ground truth lands inside frame j, fraction of them whose
    correlation row peaks at that cell); (None, nan) when no cell qualifies."""
    E, h, w = tg.valid.shape
    cell = tg.coords.round().long()
    inside = (cell[..., 0] >= 0) & (cell[..., 0] < w) & (cell[..., 1] >= 0) & (cell[..., 1] < h)
    m = (tg.valid & inside).reshape(-1)
    if not bool(m.any()):
        return None, float("nan")
    target = (cell[..., 1] * w + cell[..., 0]).reshape(-1)[m]
    logits = un.corr.reshape(E * h * w, h * w)[m].float() / temperature
    ce = torch.nn.functional.cross_entropy(logits, target)
    acc = float((logits.detach().argmax(-1) == target).float().mean())
    return ce, acc


def training_loss(un: Unrolled, tg: Targets, cfg: LossConfig) -> tuple[Tensor, dict]:
    """Total loss and its terms (floats, the last iteration's EPE and pose errors too)."""
    K = len(un.targets)
    total = torch.zeros((), dtype=torch.float64, device=un.ii.device)
    parts = {"flow": 0.0, "residual": 0.0, "pose": 0.0, "weight": 0.0, "confidence": 0.0}
    valid = tg.valid
    for k in range(K):
        g = cfg.gamma ** (K - 1 - k)
        t, w, c = un.targets[k], un.weights[k], un.coords[k]
        err = (t.double() - tg.coords.double()).norm(dim=-1)
        fl = _mean(err, valid)
        ok = valid & torch.isfinite(c).all(-1)
        rs = _mean((t.double() - torch.nan_to_num(c)).norm(dim=-1), ok)
        te, re = pose_errors(un.poses[k], un.ii, un.jj, tg.rel)
        po = (te + cfg.rotation_weight * re).mean()
        wl = _mean(-torch.log((1.0 - w.double()).clamp_min(1e-4)).mean(-1), tg.dynamic) if tg.dynamic.any() else \
            torch.zeros((), dtype=torch.float64, device=total.device)
        right = valid & (err.detach() < cfg.confidence_px)
        cf = _mean(-torch.log(w.double().clamp_min(1e-4)).mean(-1), right)
        total = total + g * (cfg.flow * fl + cfg.residual * rs + cfg.pose * po + cfg.weight * wl + cfg.confidence * cf)
        for name, v in (("flow", fl), ("residual", rs), ("pose", po), ("weight", wl), ("confidence", cf)):
            parts[name] += g * float(v.detach())
    with torch.set_grad_enabled(torch.is_grad_enabled() and cfg.match > 0):  # logged even when off
        match, match_acc = _match_loss(un, tg, cfg.match_temperature) if un.corr is not None else (None, float("nan"))
    if match is not None and cfg.match > 0:
        total = total + cfg.match * match.double()
    parts["match"] = float(match.detach()) if match is not None else float("nan")
    parts["match_acc"] = match_acc
    with torch.no_grad():  # the logged summaries
        te, re = pose_errors(un.poses[-1], un.ii, un.jj, tg.rel)
        wl_last = un.weights[-1].mean(-1)
        epe = _mean((un.targets[-1].double() - tg.coords.double()).norm(dim=-1), valid)
        h, w = tg.coords.shape[1:3]
        grid = cell_grid(h, w, torch.float64, tg.coords.device)
        epe_zero = _mean((grid - tg.coords.double()).norm(dim=-1), valid)  # predicting no motion: the bar to beat
    parts.update(
        loss=float(total.detach()), epe=float(epe), epe_zero=float(epe_zero),
        trans_err_m=float(te.mean()), rot_err_deg=float(re.mean()) * 57.29577951308232,
        weight_static=float(_mean(wl_last, valid)),
        weight_dynamic=float(_mean(wl_last, tg.dynamic)) if tg.dynamic.any() else float("nan"),
        valid_fraction=float(valid.float().mean()))
    return total, parts
