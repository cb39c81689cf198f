"""Translation from depth: a keyframe's pose aligned point-to-plane to a model of the static scene (section
``geometry``).

After the hybrid pose optimisation (:mod:`dgslam.tracking.hybrid`) a keyframe's static sensor depth (the motion
mask's static pixels, at the fine tracker's resolution) is aligned frame-to-model (KinectFusion's term,
:mod:`dgslam.geometry.point_plane`) to

* ``geometry.model: keyframes``: the sensor depth of the last ``geometry.keyframes`` keyframes (their static
  pixels) at their current poses, each a model view (a point is associated in each);
* ``geometry.model: tsdf``: a TSDF of every earlier keyframe's masked depth at its pose
  (:mod:`dgslam.mapping.tsdf`), ray-cast at the keyframe's pose;
* ``geometry.model: gaussians``: the Gaussian map's rendered depth there (opacity above
  ``tracking.opacity_threshold``), less the map's depth bias (:meth:`dgslam.tracking.fine.FineTracker.measure_depth_bias`).

With ``geometry.dof: translation`` only the translation moves: the colour flow and the map keep the rotation, which
they estimate better. The aligned pose is kept when at least ``geometry.min_inliers`` of the pixels were associated
and it lies within ``tracking.max_jump_translation`` / ``max_jump_rotation`` of the pose it started from.
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import replace
from typing import Optional, Sequence

import torch

from dgslam.gaussians.map import GaussianMap
from dgslam.geometry.camera import Intrinsics
from dgslam.geometry.point_plane import Alignment, ModelView, align, model_from_depth
from dgslam.geometry.se3 import inverse, rotation_angle
from dgslam.mapping.keyframe import downscale_depth, downscale_intrinsics, downscale_static
from dgslam.mapping.tsdf import StaticTSDF
from dgslam.render import render_from_config
from dgslam.render.config import RenderConfig
from dgslam.tracking.config import GeometryConfig, TrackingConfig
from dgslam.tracking.fine import TrackingResult
from dgslam.tracking.hybrid import Refined

Tensor = torch.Tensor
log = logging.getLogger("dgslam.tracking")
STATE_VERSION = 1


class GeometricRefiner:
    """The alignment above; ``intr``: the loop's working camera; ``seconds``: time spent here; ``last``: the last
    :class:`Alignment` (None before any)."""

    def __init__(self, cfg: GeometryConfig, tracking: TrackingConfig, render_cfg: RenderConfig, intr: Intrinsics):
        self.cfg = cfg
        self.tracking = tracking
        self.render_cfg = render_cfg
        self.intr = intr
        self.intr_small = downscale_intrinsics(intr, tracking.downscale)
        self.tsdf = StaticTSDF(cfg.tsdf) if cfg.model == "tsdf" else None
        self.seconds = 0.0
        self.aligned = 0
        self.last: Optional[Alignment] = None

    @property
    def enabled(self) -> bool:
        return self.cfg.model != "none"

    def integrate(self, depth: Tensor, static: Tensor, pose_c2w: Tensor) -> None:
        """A new keyframe (working resolution ``depth [H, W]``, ``static [H, W]``) at camera-to-world ``pose_c2w``
        joins the TSDF (``geometry.model: tsdf``; otherwise nothing to do)."""
        if self.tsdf is not None:
            t0 = time.perf_counter()
            self.tsdf.integrate(depth, static, self.intr, pose_c2w)
            self.seconds += time.perf_counter() - t0

    def _views(self, pose: Tensor, gmap: Optional[GaussianMap], depth_bias: float,
               keyframes: Sequence[tuple[Tensor, Tensor, Tensor]]) -> list[ModelView]:
        intr, c = self.intr_small, self.cfg
        if c.model == "keyframes":
            out = []
            for d, s, P in keyframes:
                d, s = downscale_depth(d, self.tracking.downscale), downscale_static(s, self.tracking.downscale)
                out.append(model_from_depth(d.cpu().to(torch.float64), s.cpu(), intr, P.to(torch.float64), c.max_step))
            return out
        if self.tsdf is not None:
            v = self.tsdf.view(intr, pose, c.max_step)
            return [] if v is None else [v]
        if gmap is None or len(gmap) == 0:
            return []
        T = inverse(pose.to(torch.float64)).to(gmap.device, gmap.dtype)
        out = render_from_config(gmap, intr, T, self.render_cfg, detach_gaussians=True)
        depth = out.depth.detach().cpu().to(torch.float64)
        if self.tracking.depth_bias_correction:
            depth = depth - depth_bias
        ok = out.alpha.detach().cpu() > self.tracking.opacity_threshold
        return [model_from_depth(depth, ok, intr, pose.to(torch.float64), c.max_step)]

    @torch.no_grad()
    def refine(self, index: int, depth: Tensor, static: Tensor, pose: Tensor,
               refined: Optional[Refined], gmap: Optional[GaussianMap] = None, depth_bias: float = 0.0,
               keyframes: Sequence[tuple[Tensor, Tensor, Tensor]] = ()) -> Optional[Refined]:
        """Align keyframe ``index`` (working resolution ``depth [H, W]``, ``static [H, W]``) from camera-to-world
        ``pose`` (the hybrid pass's, ``refined``, or the coarse one) to the model; returns the pass's result with the
        aligned pose (written back like a fine pose), or ``refined`` unchanged when there is no model yet or the
        alignment is not kept. ``gmap``, ``depth_bias``: the map (model gaussians); ``keyframes``: ``[(depth,
        static, pose)]`` at the working resolution (model keyframes, the last ``geometry.keyframes`` are used)."""
        t0 = time.perf_counter()
        try:
            views = self._views(pose, gmap, depth_bias, list(keyframes)[-self.cfg.keyframes:])
            if not views:
                return refined
            d, s = downscale_depth(depth, self.tracking.downscale), downscale_static(static, self.tracking.downscale)
            c = self.cfg
            al = align(views, d.cpu(), s.cpu(), self.intr_small, pose, c.iters, c.max_distance, c.delta, c.dof)
            self.last = al
            rel = inverse(pose.to(torch.float64)) @ al.pose
            jt, jr = float(rel[:3, 3].norm()), float(rotation_angle(rel[:3, :3]))
            if al.inliers < c.min_inliers or not math.isfinite(al.rmse):
                log.info("frame %d: geometric alignment left out: %.1f %% of the pixels associated (< geometry."
                         "min_inliers)", index, 100 * al.inliers)
                return refined
            if jt > self.tracking.max_jump_translation or jr > self.tracking.max_jump_rotation:
                log.warning("frame %d: geometric alignment moved %.1f cm / %.2f deg, beyond tracking.max_jump_*: "
                            "left out", index, 100 * jt, math.degrees(jr))
                return refined
            self.aligned += 1
            info = None
            if c.prior_weight > 0:
                k = al.hessian.shape[0]
                info = torch.zeros(6, 6, dtype=torch.float64)
                info[:k, :k] = c.prior_weight * al.points * al.hessian
            if refined is None:
                return Refined(TrackingResult(al.pose, True, solver="geometry"), info)
            return Refined(replace(refined.tracking, pose_c2w=al.pose, refined=True), info)
        finally:
            self.seconds += time.perf_counter() - t0

    def state_dict(self) -> dict:
        return {"version": STATE_VERSION, "seconds": self.seconds, "aligned": self.aligned,
                "tsdf": None if self.tsdf is None else self.tsdf.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        if state.get("version") != STATE_VERSION:
            raise ValueError(f"geometric refiner state version {state.get('version')}, this dgslam reads {STATE_VERSION}")
        self.seconds, self.aligned = float(state["seconds"]), int(state["aligned"])
        if self.tsdf is not None and state["tsdf"] is not None:
            self.tsdf.load_state_dict(state["tsdf"])
