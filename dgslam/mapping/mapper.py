"""Mapping (paper 3.4): map initialisation, per-keyframe window optimisation, adaptive adding, two-stage pruning.

One :class:`Mapper` owns the :class:`~dgslam.gaussians.GaussianMap`, its Adam optimiser (one named parameter group
per raw parameter, learning rates from ``mapping.lr_*``) and the keyframes it has mapped. Per keyframe
(:meth:`Mapper.map_keyframe`):

0. the render of the current map at this keyframe gives its novelty (the fraction of static pixels the map does not
   cover, :func:`dgslam.mapping.adding.novelty`);
1. adaptive adding from that render (:mod:`dgslam.mapping.adding`); on the first keyframe this is the
   initialisation (every static pixel is a candidate, radius times ``first_radius_factor``);
2. iterations of paper eq. (12) over the window (current, last and most overlapping keyframes): ``mapping.iters``
   (the paper's 40), or with ``mapping.adaptive_iters`` fewer for a view the map already explains, down to
   ``min_iters``;
3. pruning stage 1 among the Gaussians seen from the current view, and stage 2, the recheck of the Gaussians
   added ``recheck_delay`` keyframes ago against the last ``recheck_window`` keyframes.

Keyframe poses are not optimised here (the front end and fine tracking own them).
"""
from __future__ import annotations

import logging
import shutil
import tempfile
import weakref
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np
import torch

from dgslam.gaussians.map import GaussianMap
from dgslam.geometry.camera import Intrinsics
from dgslam.geometry.se3 import inverse
from dgslam.mapping import adding, pruning, trust
from dgslam.mapping.config import MappingConfig
from dgslam.mapping.keyframe_store import KeyframeStore
from dgslam.mapping.keyframe import MapKeyframe, apply_exposure
from dgslam.mapping.losses import mapping_loss
from dgslam.mapping.window import select_window
from dgslam.render import render_from_config
from dgslam.render.config import RenderConfig

Tensor = torch.Tensor
log = logging.getLogger("dgslam.mapping")


@dataclass
class MappingStats:
    """What one :meth:`Mapper.map_keyframe` call did."""

    frame_index: int
    window: list[int] = field(default_factory=list)
    added_stage1: int = 0
    added_stage2: int = 0
    dropped_by_radius: int = 0
    dropped_by_cap: int = 0
    pruned_rules: int = 0
    pruned_faded: int = 0
    pruned_recheck: int = 0
    novelty: float = 1.0  # fraction of the keyframe's static pixels the map did not cover before (adding.novelty)
    iters: int = 0  # optimisation iterations run
    loss_first: float = float("nan")
    loss_last: float = float("nan")
    num_gaussians: int = 0


def learning_rates(cfg: MappingConfig) -> dict[str, float]:
    """The per-group learning rates ``{GaussianMap parameter name: lr}`` from the ``mapping.lr_*`` keys."""
    return {
        "means": cfg.lr_means,
        "log_scales": cfg.lr_log_scales,
        "quats": cfg.lr_quats,
        "opacity_logits": cfg.lr_opacity_logits,
        "sh_dc": cfg.lr_sh_dc,
        "sh_rest": cfg.lr_sh_rest,
    }


class Mapper:
    """The Gaussian map and its keyframes at the map resolution ``intr`` (see the module docstring)."""

    def __init__(self, cfg: MappingConfig, render_cfg: RenderConfig, intr: Intrinsics, device: torch.device,
                 spill_dir: Optional[str] = None):
        """``spill_dir``: where the images of keyframes beyond ``mapping.keyframes_in_memory`` go (None: a temporary
        folder, removed with the store)."""
        self.cfg = cfg
        self.render_cfg = render_cfg
        self.intr = intr
        self.device = device
        self.gmap = GaussianMap.empty(device=device)
        self.gmap.make_optimizer(learning_rates(cfg))
        self.birth = torch.zeros(0, dtype=torch.long, device=device)  # [N] keyframe counter at which each Gaussian was added
        self.keyframes = KeyframeStore(self._resident_keyframes(cfg), spill_dir)  # frame index -> MapKeyframe
        if self.keyframes.in_memory > 0 and spill_dir is None:
            self.keyframes.folder = Path(tempfile.mkdtemp(prefix="dgslam-keyframes-"))
            weakref.finalize(self.keyframes, shutil.rmtree, str(self.keyframes.folder), True)
        self.order: list[int] = []  # frame indices of mapped keyframes, in order
        self.cap_warned = 0
        self._exposure: dict[int, Tensor] = {}  # frame index -> [2] (a, b) of the keyframe's affine brightness

    @staticmethod
    def _resident_keyframes(cfg: MappingConfig) -> int:
        """``mapping.keyframes_in_memory``, raised to what one mapping step touches (its window and the recheck)."""
        if cfg.keyframes_in_memory <= 0:
            return 0
        return max(cfg.keyframes_in_memory, max(2 + cfg.window_overlap, cfg.recheck_window) + 1)

    def exposure(self, frame_index: int) -> tuple[float, float]:
        """``(a, b)`` of mapped keyframe ``frame_index``: the map's colour C is seen there as ``exp(a) C + b``."""
        e = self._exposure.get(frame_index)
        return (0.0, 0.0) if e is None else (float(e[0]), float(e[1]))

    def apply_exposure(self, frame_index: int, color: Tensor) -> Tensor:
        """``color [3, h, w]`` (a render) as keyframe ``frame_index`` saw it: ``exp(a) color + b``."""
        e = self._exposure.get(frame_index)
        return apply_exposure(color, None if e is None else e.to(color.device, color.dtype))

    # ------------------------------------------------------------------ checkpoints
    STATE_VERSION = 1

    def state_dict(self) -> dict:
        """The mapper's explicit state: the map with its optimiser, the keyframes, exposures and counters."""
        return {"version": self.STATE_VERSION, "gmap": self.gmap.checkpoint_state(), "birth": self.birth,
                "keyframes": self.keyframes.state_dict(), "order": list(self.order), "cap_warned": self.cap_warned,
                "exposure": dict(self._exposure)}

    def load_state_dict(self, state: dict) -> None:
        if state.get("version") != self.STATE_VERSION:
            raise ValueError(f"mapper state of version {state.get('version')}; this dgslam reads version "
                             f"{self.STATE_VERSION}")
        self.gmap = GaussianMap.from_checkpoint_state(state["gmap"], learning_rates(self.cfg), self.device)
        self.birth = state["birth"]
        self.keyframes.load_state_dict(state["keyframes"])
        self.order = [int(k) for k in state["order"]]
        self.cap_warned = state["cap_warned"]
        self._exposure = dict(state["exposure"])

    # ------------------------------------------------------------------ bookkeeping
    def __len__(self) -> int:
        return len(self.gmap)

    def update_pose(self, frame_index: int, pose_c2w: Tensor) -> None:
        """Replace the pose of a mapped keyframe (e.g. after a bundle adjustment moved it)."""
        if frame_index in self.keyframes:
            self.keyframes.meta(frame_index).pose_c2w = pose_c2w.detach().to(torch.float64).cpu()

    def update_static(self, frame_index: int, static: Tensor) -> None:
        """Replace the static mask ``[h, w]`` bool (map resolution) of a mapped keyframe (its motion mask was re-judged)."""
        if frame_index in self.keyframes:
            kf = self.keyframes.meta(frame_index)
            if tuple(static.shape) != tuple(kf.static.shape):
                raise ValueError(f"keyframe {frame_index}: static mask {list(static.shape)}, expected {list(kf.static.shape)}")
            kf.static = static.to(kf.static.device, torch.bool)

    def _remove(self, mask: Tensor) -> int:
        n = int(mask.sum())
        if n:
            self.gmap.remove(mask)
            self.birth = self.birth[~mask]
        return n

    def render(self, pose_c2w: Tensor, **kw):
        """Render the map at camera-to-world ``pose_c2w [4, 4]`` (map resolution)."""
        T_cw = inverse(pose_c2w.to(torch.float64)).to(device=self.device, dtype=self.gmap.dtype)
        return render_from_config(self.gmap, self.intr, T_cw, self.render_cfg, **kw)

    # ------------------------------------------------------------------ the per-keyframe step
    def map_keyframe(self, kf: MapKeyframe) -> MappingStats:
        """Add ``kf`` to the map: adding, window optimisation, pruning (see the module docstring)."""
        if kf.rgb.shape[-2:] != (self.intr.height, self.intr.width):
            raise ValueError(
                f"keyframe {kf.frame_index}: image {tuple(kf.rgb.shape[-2:])} does not match the map resolution "
                f"{self.intr.height}x{self.intr.width}"
            )
        kf.pose_c2w = kf.pose_c2w.detach().to(torch.float64).cpu()
        counter = len(self.order)
        cfg = self.cfg
        stats = MappingStats(frame_index=kf.frame_index)
        render0 = None
        if counter > 0 and len(self.gmap) > 0:
            with torch.no_grad():
                render0 = self.render(kf.pose_c2w)
            stats.novelty = adding.novelty(render0.alpha, kf.depth, kf.static, cfg.add_opacity_threshold)
        self.keyframes[kf.frame_index] = kf
        if self.cfg.exposure and counter > 0:  # the first keyframe fixes the colour scale of the map (gauge)
            self._exposure[kf.frame_index] = torch.tensor(kf.exposure, dtype=torch.float64)
        self.order.append(kf.frame_index)

        if counter == 0 or cfg.add_enabled:
            self._add(kf, counter, stats, first=(counter == 0 or len(self.gmap) == 0), render=render0)

        window = select_window(
            kf.frame_index, self.order[:-1], kf.depth, {k: self.keyframes.meta(k).pose_c2w for k in self.order},
            self.intr, cfg.window_overlap, cfg.overlap_samples,
        )
        stats.window = window
        stats.iters = cfg.first_iters if counter == 0 else self.iterations(stats.novelty)
        self._optimise([self.keyframes[k] for k in window], stats, stats.iters)

        if cfg.prune_enabled and len(self.gmap):
            with torch.no_grad():
                seen = self.render(kf.pose_c2w).visible
                bad = pruning.prune_by_rules(
                    self.gmap.opacities, self.gmap.scales, seen, cfg.prune_opacity, cfg.prune_max_scale,
                    cfg.prune_axis_ratio,
                )
            stats.pruned_rules = self._remove(bad)
            faded = pruning.prune_faded(self.gmap.opacities.detach(), self.birth, seen[~bad], counter,
                                        cfg.prune_faded_opacity, cfg.prune_faded_age)
            stats.pruned_faded = self._remove(faded)
            stats.pruned_recheck = self._recheck(counter)
        stats.num_gaussians = len(self.gmap)
        log.debug("keyframe %d mapped: %s", kf.frame_index, stats)
        return stats

    def iterations(self, novelty: float) -> int:
        """Optimisation iterations of a (not first) keyframe of this ``novelty`` (``mapping.adaptive_iters``)."""
        cfg = self.cfg
        if not cfg.adaptive_iters:
            return cfg.iters
        lo = min(cfg.min_iters, cfg.iters)
        frac = 1.0 if cfg.novelty_full <= 0 else min(1.0, novelty / cfg.novelty_full)
        return int(round(lo + (cfg.iters - lo) * frac))

    # ------------------------------------------------------------------ adding (paper 3.4)
    def _add(self, kf: MapKeyframe, counter: int, stats: MappingStats, first: bool, render=None) -> None:
        """``render``: the current map's render at ``kf`` (:meth:`map_keyframe` made it for the novelty); unused when
        ``first`` (the map is empty or this is the initialisation)."""
        cfg = self.cfg
        if first:
            alpha = rdepth = None
            stride1 = cfg.add_stride  # initialisation: every static pixel is a candidate
            factor = cfg.first_radius_factor
        else:
            alpha, rdepth = render.alpha.detach(), render.depth.detach()
            stride1 = cfg.uniform_stride
            factor = 1.0
        cand = adding.candidate_pixels(
            alpha, rdepth, kf.depth, kf.static, cfg.unseen_opacity, stride1, cfg.add_opacity_threshold,
            cfg.add_depth_threshold, cfg.add_stride,
        )
        if cand.pixels.numel() == 0:
            return
        radius = adding.insertion_radius(kf.rgb, cfg.radius_min, cfg.radius_max, cfg.grad_low, cfg.grad_high) * factor
        pts = adding.backproject_pixels(kf.depth, self.intr, kf.pose_c2w.to(kf.depth.device), cand.pixels)
        pts_np = pts.detach().double().cpu().numpy()
        r_np = radius.reshape(-1)[cand.pixels].double().cpu().numpy()
        existing = self.gmap.means.detach().double().cpu().numpy()
        keep = adding.far_from_existing(pts_np, r_np, existing)
        keep[keep] = adding.thin_candidates(pts_np[keep], r_np[keep])
        stats.dropped_by_radius = int((~keep).sum())
        idx = np.nonzero(keep)[0]
        room = cfg.max_gaussians - len(self.gmap)
        if len(idx) > room:
            stats.dropped_by_cap = len(idx) - max(room, 0)
            idx = idx[: max(room, 0)]
            self.cap_warned += 1
            log.warning(
                "Gaussian cap mapping.max_gaussians=%d reached at frame %d: %d new Gaussians not added "
                "(raise mapping.max_gaussians or mapping.radius_min to map more)",
                cfg.max_gaussians, kf.frame_index, stats.dropped_by_cap,
            )
        if len(idx) == 0:
            return
        sel = torch.as_tensor(idx, dtype=torch.long, device=pts.device)
        new_pts = pts[sel]
        scales = adding.knn_scales(pts_np[idx], existing, cfg.init_knn, cfg.init_scale_min, cfg.init_scale_max)
        scales = np.clip(scales * cfg.init_scale_factor, cfg.init_scale_min, cfg.init_scale_max)
        rgb = kf.rgb.reshape(3, -1)[:, cand.pixels[sel]].T
        params = adding.new_gaussian_params(
            new_pts.to(self.device, self.gmap.dtype), rgb.to(self.device, self.gmap.dtype),
            torch.as_tensor(scales, dtype=self.gmap.dtype, device=self.device), cfg.init_opacity,
        )
        self.gmap.add(**params)
        self.birth = torch.cat([self.birth, torch.full((len(idx),), counter, dtype=torch.long, device=self.device)])
        st = cand.stage[sel]
        stats.added_stage1 = int((st == 1).sum())
        stats.added_stage2 = int((st == 2).sum())

    # ------------------------------------------------------------------ optimisation (paper eq. (12))
    def _optimise(self, window: list[MapKeyframe], stats: MappingStats, iters: int) -> None:
        cfg = self.cfg
        if len(self.gmap) == 0 or iters <= 0:
            return
        opt = self.gmap.optimizer
        # the window's exposures, optimised with the map (their own Adam; the first keyframe's is fixed at (0, 0))
        expo = {kf.frame_index: self._exposure[kf.frame_index].to(self.device, self.gmap.dtype).requires_grad_(True)
                for kf in window if kf.frame_index in self._exposure}
        eopt = torch.optim.Adam(list(expo.values()), lr=cfg.lr_exposure) if expo else None
        weights = self._trust_weights(window, expo) if cfg.trust else {}
        k = 0
        for it in range(iters):
            opt.zero_grad(set_to_none=True)
            if eopt is not None:
                eopt.zero_grad(set_to_none=True)
            total = 0.0
            loss = None
            for _ in range(max(1, min(cfg.frames_per_iter, len(window)))):
                kf = window[k % len(window)]
                k += 1
                out = self.render(kf.pose_c2w)
                l, _ = mapping_loss(
                    apply_exposure(out.color, expo.get(kf.frame_index)), out.depth, kf.rgb, kf.depth, kf.static, cfg.w_color, cfg.w_ssim, cfg.w_depth,
                    cfg.ssim_window, cfg.ssim_sigma, weight=weights.get(kf.frame_index),
                )
                loss = l if loss is None else loss + l
                total += float(l.detach())
            loss.backward()
            opt.step()
            if eopt is not None:
                eopt.step()
            if it == 0:
                stats.loss_first = total
            stats.loss_last = total
        for f, e in expo.items():
            self._exposure[f] = e.detach().to("cpu", torch.float64)

    @torch.no_grad()
    def _trust_weights(self, window: list[MapKeyframe], expo: dict[int, Tensor]) -> dict[int, Tensor]:
        """``mapping.trust``: per-pixel weights ``[h, w]`` of the window's keyframes (dgslam.mapping.trust) from the
        map's render at the start of this window's optimisation."""
        cfg = self.cfg
        if len(window) < 2:
            return {}
        res = []
        for kf in window:
            color = apply_exposure(self.render(kf.pose_c2w).color, expo.get(kf.frame_index))
            res.append(trust.colour_residual(color, kf.rgb, kf.static))
        cons = trust.consistency_weights(res, [kf.depth for kf in window], [kf.pose_c2w.to(self.device) for kf in window],
                                         self.intr, cfg.trust_sigma, cfg.recheck_depth_tolerance)
        blur = trust.blur_weights([kf.rgb for kf in window], cfg.trust_blur_power)
        return {kf.frame_index: trust.smooth_weights(c, cfg.trust_radius) * b for kf, c, b in zip(window, cons, blur)}

    # ------------------------------------------------------------------ pruning stage 2 (recheck)
    def _recheck(self, counter: int) -> int:
        cfg = self.cfg
        target = counter - cfg.recheck_delay
        if target < 0:
            return 0
        cand = self.birth == target
        if not bool(cand.any()):
            return 0
        ids = self.order[max(0, counter + 1 - cfg.recheck_window): counter + 1]
        kfs = [self.keyframes[i] for i in ids]
        remove = pruning.recheck_observations(
            self.gmap.means.detach(), cand, [k.depth for k in kfs], [k.static for k in kfs],
            [k.pose_c2w.to(self.device) for k in kfs], self.intr, cfg.recheck_depth_tolerance,
            cfg.recheck_min_observations, cfg.recheck_depth_tolerance_quad, cfg.recheck_unchecked_neutral,
        )
        return self._remove(remove)
