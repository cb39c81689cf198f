"""The masked dense bundle adjustment of the front end's keyframe window (paper section 3.3, eq. (8)).

One *round* (:meth:`WindowBA.round`): the current poses and inverse depths induce, for every edge (i -> j) of the
factor graph, where each 1/8-grid cell of keyframe i lands in keyframe j; the update operator revises that to a
target p*_ij with a confidence w_ij; then Gauss-Newton steps (:func:`dgslam.frontend.ba.dense_ba`) minimise

    E(G, d) = sum_(i,j) || p*_ij - Pi(G_ij o Pi^-1(p_i, d_i)) ||^2_{Sigma_ij * M}          (paper eq. (8))

over the window's poses and depths, with Sigma_ij = diag(w_ij) times the motion mask M (static cells,
:func:`dgslam.frontend.cells.masked_weight`) and a Huber weight (``ba_huber``). Also here: the edge proposal of a
new keyframe, the final global BA over every keyframe, the pose-only BA that places a frame against one keyframe
(the trajectory filler's step), and the flow evidence on one keyframe's pose (:meth:`WindowBA.flow_cost`).

Poses are world-to-camera inside the BA; everything is float64 (the operator's targets are float32).
"""
from __future__ import annotations

import time
from typing import Optional

import torch

from dgslam.frontend.ba import BAParams, dense_ba
from dgslam.frontend.cells import masked_weight
from dgslam.frontend.config import FrontendConfig
from dgslam.frontend.factor_graph import EdgeData, FactorGraph, limit_new_pairs, select_proximity_edges
from dgslam.frontend.keyframe_window import KeyframeWindow
from dgslam.frontend.operators.base import FlowRevision, UpdateOperator
from dgslam.frontend.trajectory_filler import Anchor
from dgslam.geometry import se3
from dgslam.geometry.camera import Intrinsics
from dgslam.geometry.projective import reproject

Tensor = torch.Tensor
F64 = torch.float64


class WindowBA:
    """BA rounds over the keyframes of ``window`` along the edges of ``graph``, with the operator each call names.

    ``gintr``: the intrinsics of the 1/8 grid; ``timings``: seconds spent are added to its ``flow`` and ``ba``."""

    def __init__(self, cfg: FrontendConfig, gintr: Intrinsics, device: torch.device, window: KeyframeWindow,
                 graph: FactorGraph, timings: dict[str, float]):
        self.cfg = cfg
        self.gintr = gintr
        self.device = device
        self.window = window
        self.graph = graph
        self.timings = timings
        self.params = BAParams(lm=cfg.ba_lm, ep=cfg.ba_ep, disp_damping=cfg.ba_disp_damping,
                               prior_weight=cfg.depth_prior_weight, min_depth=cfg.min_depth, min_disp=cfg.min_disp)

    def update(self, op: UpdateOperator, ii: Tensor, jj: Tensor, coords: Tensor, valid: Tensor) -> FlowRevision:
        """The operator's revision of edges (ii, jj) from the induced ``coords [E, h, w, 2]`` (timed as flow)."""
        tf = time.perf_counter()
        rev = op.update(ii, jj, coords.float(), valid)
        self.timings["flow"] += time.perf_counter() - tf
        return rev

    def weight(self, weight: Tensor, masks: Tensor, li: Tensor, lj: Tensor, coords: Tensor,
               target: Optional[Tensor] = None) -> Tensor:
        """Sigma_ij * M of eq. (8): operator weight [E, h, w, 2] x motion mask (source cells, and target frame where
        the cell lands if ``mask_target_frame``) x Huber weight of the residual ``target - coords`` (``ba_huber``)."""
        if self.cfg.mask_target_frame:
            w = masked_weight(weight.to(F64), masks, li, lj, coords)
        else:
            w = masked_weight(weight.to(F64), masks, li)
        if target is not None and self.cfg.ba_huber > 0:
            r = (target.to(F64) - coords.to(F64)).norm(dim=-1, keepdim=True)
            w = w * (self.cfg.ba_huber / r.clamp_min(self.cfg.ba_huber))
        return w

    def round(self, op: UpdateOperator, edges: Optional[tuple[Tensor, Tensor]] = None,
              fixed_first: Optional[int] = None) -> None:
        """One round: induced coords -> update operator -> dense BA over the frames of the edges (default: the
        graph's active edges, plus its inactive ones within the window with ``use_inactive``; the graph's ``last``
        and ages are then updated). The oldest ``fixed_first`` (default ``ba_fixed_poses``) and pinned poses stay."""
        cfg, g, win_kf = self.cfg, self.graph, self.window
        ii, jj = edges if edges is not None else (g.ii, g.jj)
        if ii.numel() == 0:
            return
        frames = set(ii.tolist()) | set(jj.tolist())
        recent = set(win_kf.order[-(cfg.frontend_window + cfg.inactive_margin):])
        if edges is None:
            g.prune_inactive(recent)
        inac = g.inactive_within(recent) if (cfg.use_inactive and edges is None) else None
        if inac is not None and inac.numel():
            frames |= set(g.ii_inac[inac].tolist()) | set(g.jj_inac[inac].tolist())
        frames = sorted(frames, key=win_kf.order.index)
        poses, disps, prior, masks, pos = win_kf.stack(frames)
        li = torch.tensor([pos[f] for f in ii.tolist()], device=self.device)
        lj = torch.tensor([pos[f] for f in jj.tolist()], device=self.device)
        rep = reproject(poses, disps, self.gintr, li, lj, min_depth=cfg.min_depth)
        rev = self.update(op, ii, jj, rep.coords, rep.valid)
        if edges is None:
            g.last = EdgeData(ii.clone(), jj.clone(), rev.target, rev.weight, rep.coords.float())
            g.age = g.age + 1
        target = rev.target.to(F64)
        weight = self.weight(rev.weight, masks, li, lj, rep.coords, rev.target)
        bi, bj = li, lj
        if inac is not None and inac.numel():
            ia = torch.tensor([pos[f] for f in g.ii_inac[inac].tolist()], device=self.device)
            ja = torch.tensor([pos[f] for f in g.jj_inac[inac].tolist()], device=self.device)
            rep_a = reproject(poses, disps, self.gintr, ia, ja, min_depth=cfg.min_depth)
            wa = self.weight(g.weight_inac[inac], masks, ia, ja, rep_a.coords, g.target_inac[inac])
            bi, bj = torch.cat([li, ia]), torch.cat([lj, ja])
            target = torch.cat([target, g.target_inac[inac].to(F64)])
            weight = torch.cat([weight, wa])
        eta = None
        if rev.damping is not None and rev.damping_frames is not None:
            eta = torch.zeros_like(disps)
            for row, f in enumerate(rev.damping_frames.tolist()):
                if f in pos:
                    eta[pos[f]] = rev.damping[row].to(F64)
                    win_kf.kf[f].eta = rev.damping[row].to(F64)
        nfix = cfg.ba_fixed_poses if fixed_first is None else fixed_first
        fixed = torch.zeros(len(frames), dtype=torch.bool, device=self.device)
        fixed[: max(nfix, 0)] = True
        for f in win_kf.pinned:
            if f in pos:
                fixed[pos[f]] = True
        if bool(fixed.all()):
            return
        tb = time.perf_counter()
        poses, disps = dense_ba(poses, disps, self.gintr, bi, bj, target, weight, fixed, self.params,
                                iters=cfg.ba_iters, disp_prior=prior, eta=eta, pose_prior=win_kf.pose_prior(frames))
        self.timings["ba"] += time.perf_counter() - tb
        for f, k in pos.items():
            win_kf.kf[f].pose_cw = poses[k]
            win_kf.kf[f].disp = disps[k]

    def distance(self, src: list[int], dst: list[int]) -> Tensor:
        """Flow distance (1/8-grid px) of keyframe pairs (src[k] -> dst[k])."""
        return self.window.distance(src, dst, self.gintr, self.cfg.beta, self.cfg.min_depth)

    def propose_edges(self, op: UpdateOperator) -> None:
        """Edges of the newest keyframe: neighbours and proximity edges among the newest ``proximity_sources``
        keyframes and the window (``max_new_pairs`` bounds the pairs the operator has no state for)."""
        cfg, order = self.cfg, self.window.order
        t = len(order)
        t0 = max(t - cfg.proximity_sources, 0)
        t1 = max(t - cfg.frontend_window, 0)
        src = order[t0:]
        dst = order[t1:]
        si = [f for f in src for _ in dst]
        dj = [g for _ in src for g in dst]
        dist = self.distance(si, dj).reshape(len(src), len(dst))
        posmap = {f: k for k, f in enumerate(order)}
        existing = [(posmap[i], posmap[j]) for i, j in zip(self.graph.ii.tolist(), self.graph.jj.tolist())]
        es = select_proximity_edges(t, t0, t1, dist, existing, cfg.frontend_radius, cfg.frontend_nms,
                                    cfg.frontend_thresh, cfg.max_factors)
        if cfg.max_new_pairs >= 0:
            live = self.graph.pairs()
            es = limit_new_pairs(
                es, lambda i, j: (order[i], order[j]) in live or op.has_pair(order[i], order[j]),
                cfg.max_new_pairs, lambda i, j: max(i, j) == t - 1 and min(i, j) >= t - 2 - cfg.frontend_radius)
        self.graph.retire_old(op.retire_edges)
        self.graph.add([(order[i], order[j]) for i, j in es], op.retire_edges, remove_old=True)

    def drop_redundant(self, op: UpdateOperator) -> Optional[tuple[int, Anchor]]:
        """Remove the second-newest keyframe b when its flow distance to the one before, a, is below
        ``keyframe_thresh`` (its edges and its frame in ``op`` go too): (b, b's anchor to a), else None."""
        order = self.window.order
        if len(order) < 3:
            return None
        a, b = order[-3], order[-2]
        if not self.distance([a, b], [b, a]).mean() < self.cfg.keyframe_thresh:
            return None
        anchor = self.window.remove(b, a)
        self.graph.remove_frame(b, op.drop_edges)
        op.remove_frame(b)
        return b, anchor

    def release_old_frames(self, op: UpdateOperator) -> None:
        """Free ``op``'s data of keyframes that can no longer get edges (unless a global BA needs them)."""
        if self.cfg.global_ba:
            return
        keep = set(self.window.window()) | set(self.graph.ii.tolist()) | set(self.graph.jj.tolist())
        for f in sorted(self.window.in_op - keep):
            op.remove_frame(f)
            self.window.in_op.discard(f)

    def global_ba(self, op: UpdateOperator) -> None:
        """BA over all keyframes: neighbour + proximity edges (the ``global_ba_*`` settings), first keyframe fixed."""
        cfg, order = self.cfg, self.window.order
        t = len(order)
        src = [f for f in order for _ in order]
        dst = [g for _ in order for g in order]
        dist = self.distance(src, dst).reshape(t, t)
        es = select_proximity_edges(t, 0, 0, dist, [], cfg.global_ba_radius, cfg.global_ba_nms, cfg.global_ba_thresh,
                                    cfg.global_ba_factors_per_keyframe * t)
        pairs = sorted(set((order[i], order[j]) for i, j in es if i != j))
        ii = torch.tensor([p[0] for p in pairs], device=self.device)
        jj = torch.tensor([p[1] for p in pairs], device=self.device)
        for _ in range(cfg.global_ba_rounds):
            self.round(op, edges=(ii, jj), fixed_first=1)
        active = set(zip(self.graph.ii.tolist(), self.graph.jj.tolist()))  # their cached flows stay (start-up BA)
        gone = [k for k, p in enumerate(pairs) if p not in active]
        op.drop_edges(ii[gone], jj[gone])

    def place(self, op: UpdateOperator, idx: int, last: int, init_cw: Tensor, mask: Tensor) -> Tensor:
        """[4, 4] world-to-camera pose of frame ``idx`` (added to ``op``) by a pose-only BA (``filler_rounds`` update
        rounds) against keyframe ``last``, from ``init_cw``; ``mask [h, w]``: the frame's static cells."""
        kf = self.window.kf[last]
        poses = torch.stack([kf.pose_cw, init_cw])
        disps = torch.stack([kf.disp, kf.disp])  # the frame's disp is unused (it is no source)
        masks = torch.stack([kf.mask, mask])
        li, lj = torch.tensor([0], device=self.device), torch.tensor([1], device=self.device)
        fi, fj = torch.tensor([last], device=self.device), torch.tensor([idx], device=self.device)
        fixed = torch.tensor([True, False], device=self.device)
        for _ in range(self.cfg.filler_rounds):
            rep = reproject(poses, disps, self.gintr, li, lj, min_depth=self.cfg.min_depth)
            rev = self.update(op, fi, fj, rep.coords, rep.valid)
            wgt = self.weight(rev.weight, masks, li, lj, rep.coords, rev.target)
            tb = time.perf_counter()
            poses, _ = dense_ba(poses, disps, self.gintr, li, lj, rev.target.to(F64), wgt, fixed, self.params,
                                iters=self.cfg.filler_ba_iters, motion_only=True)
            self.timings["ba"] += time.perf_counter() - tb
        op.drop_edges(fi, fj)
        return poses[1]

    def flow_cost(self, idx: int, pose_c2w: Optional[Tensor] = None) -> float:
        """The flow evidence on keyframe ``idx``'s pose: the weighted squared residual ``sum w |target - coords|^2``
        (1/8-grid pixels^2) of the last update round's edges that touch it, with its pose replaced by ``pose_c2w``
        ([4, 4] camera-to-world; None = its current pose) and every other pose and depth as they are. NaN when it
        has no such edge."""
        kfs = self.window.kf
        e = self.graph.last
        if e is None or e.ii.numel() == 0:
            return float("nan")
        sel = ((e.ii == idx) | (e.jj == idx)).nonzero().reshape(-1)
        sel = torch.tensor([int(s) for s in sel if int(e.ii[s]) in kfs and int(e.jj[s]) in kfs],
                           dtype=torch.long, device=self.device)
        if sel.numel() == 0:
            return float("nan")
        ii, jj = e.ii[sel], e.jj[sel]
        frames = sorted(set(ii.tolist()) | set(jj.tolist()), key=self.window.order.index)
        poses, disps, _, masks, pos = self.window.stack(frames)
        if pose_c2w is not None:
            poses = poses.clone()
            poses[pos[idx]] = se3.inverse(pose_c2w.to(F64).to(self.device))
        li = torch.tensor([pos[f] for f in ii.tolist()], device=self.device)
        lj = torch.tensor([pos[f] for f in jj.tolist()], device=self.device)
        rep = reproject(poses, disps, self.gintr, li, lj, min_depth=self.cfg.min_depth)
        target = e.target[sel].to(F64)
        w = self.weight(e.weight[sel], masks, li, lj, rep.coords, target) * rep.valid[..., None]
        return float((w * (target - rep.coords) ** 2).sum())
