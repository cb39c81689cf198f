"""Fine camera tracking against the Gaussian map (paper 3.3, eq. (9)-9).

Two solvers (``tracking.solver``):

* ``gauss_newton`` (default): Levenberg-Marquardt on the IRLS form of the same L1 cost
  (:mod:`dgslam.tracking.gauss_newton`) with the analytic pose Jacobian of the render
  (:mod:`dgslam.tracking.jacobian`) and, with ``tracking.exposure``, the frame's affine brightness ``exp(a) C + b``
  as two more unknowns; one render per iteration (no backward pass), a step kept only when the render at the new
  pose has a lower cost. The reliable mask below is taken at the coarse pose and held fixed.
* ``adam``: the paper's first-order scheme, described next.

Starting from the coarse (front-end) pose, the world-to-camera pose is refined by a left twist
``T_cw = exp([v, w]) @ T_cw0`` (the project's convention, :mod:`dgslam.geometry.se3`) with Adam for
``tracking.iters`` iterations on

    w_color * L1(colour) + w_depth * L1(depth, valid sensor depth only)

over pixels that are static in the motion mask AND reliable (accumulated opacity > ``tau_track``, eq. (9)) AND, with
``outlier_depth_residual > 0``, whose rendered depth at the start agrees with the sensor depth within that bound
(pixels without sensor depth keep their colour term). The reliable mask is taken from the render at the starting
pose and held fixed, so the losses of all iterates are comparable and the lowest-loss pose is kept.

Fallbacks (each returns the coarse pose with a reason): too few reliable static pixels; the loss exploding
(non-finite or above ``explode_factor`` x the starting loss); the refined pose jumping further than
``max_jump_translation`` / ``max_jump_rotation`` from the coarse pose.

Only keyframes are refined by the SLAM loop: a non-keyframe's output pose comes from the front end's trajectory
filler (relative to its keyframes), so refining it would cost time and change nothing.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Optional

import torch

from dgslam.gaussians.map import GaussianMap
from dgslam.geometry.camera import Intrinsics
from dgslam.geometry.se3 import inverse, orthonormalize, rotation_angle, se3_exp
from dgslam.mapping.losses import masked_l1
from dgslam.render import render_from_config
from dgslam.render.config import RenderConfig
from dgslam.tracking.config import TrackingConfig
from dgslam.tracking.gauss_newton import Residuals, damped_step, normal_equations, weighted_l1
from dgslam.tracking.jacobian import render_pose_jacobian

Tensor = torch.Tensor
log = logging.getLogger("dgslam.tracking")


@dataclass(frozen=True)
class FinePixels:
    """The pixels one fine tracking call took its cost over (at the tracker's resolution ``h x w``): rgb ``[3, h, w]``,
    depth ``[h, w]`` metres, the reliable static ``mask`` and its ``depth_mask`` part (``[h, w]`` bool), and the depth
    bias (metres) it subtracted."""

    rgb: Tensor
    depth: Tensor
    mask: Tensor
    depth_mask: Tensor
    bias: float


@dataclass
class TrackingResult:
    """Outcome of :meth:`FineTracker.track`.

    pose_c2w: ``[4, 4]`` float64 camera-to-world pose to use (refined, or the coarse one on fallback).
    refined: True when the fine pose was accepted. reason: "" or why the coarse pose was kept.
    failure: True when the optimisation itself failed (loss exploding, pose jump), not merely skipped.
    loss_start / loss_best: tracking loss at the coarse pose and at the kept pose. iters: iterations run.
    reliable_fraction: fraction of the image that is static and reliable.
    jump_translation (metres) / jump_rotation (radians): refined minus coarse.
    """

    pose_c2w: Tensor
    refined: bool
    reason: str = ""
    failure: bool = False
    loss_start: float = float("nan")
    loss_best: float = float("nan")
    iters: int = 0
    reliable_fraction: float = 0.0
    jump_translation: float = 0.0
    jump_rotation: float = 0.0
    exposure: tuple[float, float] = (0.0, 0.0)
    solver: str = "adam"
    fusion_t: float = 1.0  # tracking.fusion evidence: where on the coarse (0) -> fine (1) geodesic the pose was taken


def tracking_loss(color: Tensor, depth: Tensor, rgb: Tensor, sensor_depth: Tensor, mask: Tensor, depth_mask: Tensor,
                  w_color: float, w_depth: float) -> Tensor:
    """Paper eq. (10) with L1: ``w_color * L1(colour over mask) + w_depth * L1(depth over depth_mask)`` (scalar)."""
    return w_color * masked_l1(color, rgb, mask) + w_depth * masked_l1(depth, sensor_depth, depth_mask)


class FineTracker:
    """Refines camera poses against a :class:`GaussianMap` rendered at resolution ``intr``."""

    def __init__(self, cfg: TrackingConfig, render_cfg: RenderConfig, intr: Intrinsics, device: torch.device):
        self.cfg = cfg
        self.render_cfg = render_cfg
        self.intr = intr
        self.device = device

    def _reliable(self, alpha: Tensor, rendered_depth: Tensor, depth: Tensor, static: Tensor) -> Tensor:
        """``[h, w]`` bool: static, opaque enough (``tracking.opacity_threshold``, paper eq. (9)) and, with
        ``tracking.outlier_depth_residual`` > 0, without sensor depth or with the rendered depth within that bound of it
        (dynamic parts the mask missed, map holes: not the static map)."""
        ok = static & (alpha > self.cfg.opacity_threshold)
        if self.cfg.outlier_depth_residual > 0:
            ok &= (depth <= 0) | ((rendered_depth - depth).abs() <= self.cfg.outlier_depth_residual)
        return ok

    @torch.no_grad()
    def measure_depth_bias(self, gmap: GaussianMap, depth: Tensor, static: Tensor, pose_c2w: Tensor) -> float:
        """Median rendered-minus-sensor depth (metres) of the map at a keyframe it was just optimised on.

        ``depth [h, w]`` (metres, 0 invalid) and ``static [h, w]`` bool at this tracker's resolution; ``pose_c2w`` the
        keyframe's pose. Alpha compositing through a surface of overlapping Gaussians weights the front ones more, so
        the expected depth lies a fraction of a Gaussian's extent in front of the surface (about 1 cm at the default
        map resolution); measured where the pose is the one the map was fitted to, it is the map's bias and not a
        pose error, and fine tracking subtracts it (``tracking.depth_bias_correction``). Returns 0.0 when fewer than
        ``tracking.min_reliable_fraction`` of the pixels qualify.
        """
        if len(gmap) == 0:
            return 0.0
        dt, dev = gmap.dtype, gmap.device
        out = render_from_config(gmap, self.intr, inverse(pose_c2w.to(torch.float64).cpu()).to(dev, dt), self.render_cfg,
                                 detach_gaussians=True)
        depth, static = depth.to(dev, dt), static.to(dev)
        ok = self._reliable(out.alpha, out.depth, depth, static) & (depth > 0)
        if float(ok.float().mean()) < self.cfg.min_reliable_fraction:
            return 0.0
        return float((out.depth - depth)[ok].median())

    def track(self, gmap: GaussianMap, rgb: Tensor, depth: Tensor, static: Tensor, pose_c2w: Tensor,
              frame_index: int = -1, exposure: tuple[float, float] = (0.0, 0.0), depth_bias: float = 0.0
              ) -> TrackingResult:
        """Refine ``pose_c2w [4, 4]`` (coarse camera-to-world) on ``rgb [3, h, w]``, ``depth [h, w]`` (metres, 0
        invalid), ``static [h, w]`` bool. ``exposure``: the starting ``(a, b)`` of the frame's affine brightness
        (``tracking.exposure``; e.g. the last keyframe's), ignored by the Adam solver. ``depth_bias``: metres, the
        map's rendered-minus-sensor depth (:meth:`measure_depth_bias`), subtracted with
        ``tracking.depth_bias_correction``."""
        return self.track_pixels(gmap, rgb, depth, static, pose_c2w, frame_index, exposure, depth_bias)[0]

    def track_pixels(self, gmap: GaussianMap, rgb: Tensor, depth: Tensor, static: Tensor, pose_c2w: Tensor,
                     frame_index: int = -1, exposure: tuple[float, float] = (0.0, 0.0), depth_bias: float = 0.0
                     ) -> tuple[TrackingResult, Optional[FinePixels]]:
        """:meth:`track`, and the pixels its cost was taken over (None when it stopped before it had a reliable mask),
        for :meth:`cost` at other poses."""
        cfg = self.cfg
        coarse = pose_c2w.detach().to(torch.float64).cpu()
        if len(gmap) == 0:
            return self._fallback(coarse, "the map is empty", frame_index), None
        bias = depth_bias if cfg.depth_bias_correction else 0.0
        if cfg.solver == "gauss_newton":
            return self._track_gauss_newton(gmap, rgb, depth, static, coarse, frame_index, exposure, bias)
        return self._track_adam(gmap, rgb, depth, static, coarse, frame_index, bias)

    def _track_adam(self, gmap: GaussianMap, rgb: Tensor, depth: Tensor, static: Tensor, coarse: Tensor,
                    frame_index: int, bias: float) -> tuple[TrackingResult, Optional[FinePixels]]:
        """``tracking.solver: adam``: the paper's first-order scheme (module docstring)."""
        cfg = self.cfg
        pixels = None
        dt, dev = gmap.dtype, gmap.device
        T0 = inverse(coarse).to(device=dev, dtype=dt)
        rgb, depth, static = rgb.to(dev, dt), depth.to(dev, dt), static.to(dev)
        v = torch.zeros(3, dtype=dt, device=dev, requires_grad=True)
        w = torch.zeros(3, dtype=dt, device=dev, requires_grad=True)
        opt = torch.optim.Adam([{"params": [v], "lr": cfg.lr_translation}, {"params": [w], "lr": cfg.lr_rotation}])
        mask = depth_mask = None
        best_loss, best_T = math.inf, T0
        loss_start = math.nan
        frac = 0.0
        failure_reason = ""
        it = 0
        for it in range(cfg.iters):
            T = se3_exp(torch.cat([v, w])) @ T0
            out = render_from_config(gmap, self.intr, T, self.render_cfg, detach_gaussians=True)
            rdepth = out.depth - bias
            if mask is None:
                mask = self._reliable(out.alpha.detach(), rdepth.detach(), depth, static)
                frac = float(mask.float().mean())
                if frac < cfg.min_reliable_fraction:
                    return self._fallback(
                        coarse,
                        f"{frac:.1%} of pixels are static and reliable (< tracking.min_reliable_fraction="
                        f"{cfg.min_reliable_fraction})", frame_index, reliable_fraction=frac,
                    ), None
                depth_mask = mask & (depth > 0)
                pixels = FinePixels(rgb, depth, mask, depth_mask, bias)
            loss = tracking_loss(out.color, rdepth, rgb, depth, mask, depth_mask, cfg.w_color, cfg.w_depth)
            lf = float(loss.detach())
            if it == 0:
                loss_start = lf
            if not math.isfinite(lf) or lf > cfg.explode_factor * loss_start:
                failure_reason = f"loss exploded at iteration {it} ({lf:.4g} from {loss_start:.4g})"
                break
            if lf < best_loss:
                best_loss, best_T = lf, T.detach()
            if it < cfg.iters - 1:
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
        out = self._accept(coarse, best_T, frame_index, loss_start=loss_start, loss_best=best_loss, iters=it + 1,
                           reliable_fraction=frac)
        if out.refined and failure_reason:
            log.warning("frame %d: fine tracking failure: %s; kept the best pose before it", frame_index, failure_reason)
            out.reason, out.failure = failure_reason, True
        return out, pixels

    def _accept(self, coarse: Tensor, T_cw: Tensor, frame_index: int, **info) -> TrackingResult:
        """The refined world-to-camera ``T_cw`` as the result, or the coarse-pose fallback (a failure) when it lies
        further than ``tracking.max_jump_translation`` / ``max_jump_rotation`` from ``coarse``."""
        cfg = self.cfg
        refined = orthonormalize(inverse(T_cw.to(torch.float64).cpu()))  # the map's float32 off SO(3) otherwise
        rel = inverse(coarse) @ refined
        jt = float(rel[:3, 3].norm())
        jr = float(rotation_angle(rel[:3, :3]))
        info.update(jump_translation=jt, jump_rotation=jr)
        if jt > cfg.max_jump_translation or jr > cfg.max_jump_rotation:
            reason = (f"pose jump {jt * 100:.1f} cm / {math.degrees(jr):.2f} deg beyond tracking.max_jump_translation="
                      f"{cfg.max_jump_translation} m / max_jump_rotation={cfg.max_jump_rotation} rad")
            return self._fallback(coarse, reason, frame_index, failure=True, **info)
        return TrackingResult(refined, True, **info)

    def _residuals(self, out, rgb: Tensor, depth: Tensor, mask: Tensor, depth_mask: Tensor, a: float, b: float,
                   bias: float) -> Residuals:
        gain = math.exp(a) if self.cfg.exposure else 1.0
        off = b if self.cfg.exposure else 0.0
        return Residuals(gain * out.color + off - rgb, out.depth - bias - depth, mask, depth_mask)

    @torch.no_grad()
    def _track_gauss_newton(self, gmap: GaussianMap, rgb: Tensor, depth: Tensor, static: Tensor, coarse: Tensor,
                            frame_index: int, exposure: tuple[float, float], bias: float
                            ) -> tuple[TrackingResult, Optional[FinePixels]]:
        """``tracking.solver: gauss_newton``: Levenberg-Marquardt on the IRLS form of eq. (10) (dgslam.tracking.gauss_newton)
        with the analytic render Jacobian (dgslam.tracking.jacobian); one render per iteration, a step is kept only
        when the render at the new pose has a lower cost (else the damping grows)."""
        cfg = self.cfg
        dt, dev = gmap.dtype, gmap.device
        rgb, depth, static = rgb.to(dev, dt), depth.to(dev, dt), static.to(dev)
        T = inverse(coarse).to(device=dev, dtype=dt)
        a, b = (float(exposure[0]), float(exposure[1])) if cfg.exposure else (0.0, 0.0)
        out = render_from_config(gmap, self.intr, T, self.render_cfg, detach_gaussians=True)
        mask = self._reliable(out.alpha, out.depth - bias, depth, static)
        frac = float(mask.float().mean())
        if frac < cfg.min_reliable_fraction:
            return self._fallback(
                coarse, f"{frac:.1%} of pixels are static and reliable (< tracking.min_reliable_fraction="
                f"{cfg.min_reliable_fraction})", frame_index, reliable_fraction=frac, solver="gauss_newton",
            ), None
        depth_mask = mask & (depth > 0)
        pixels = FinePixels(rgb, depth, mask, depth_mask, bias)
        res = self._residuals(out, rgb, depth, mask, depth_mask, a, b, bias)
        loss = weighted_l1(res, cfg.w_color, cfg.w_depth)
        loss_start = loss
        n = 8 if cfg.exposure else 6
        ridge = torch.zeros(n, dtype=torch.float64)
        if cfg.exposure:
            ridge[6:] = cfg.exposure_prior
        lam = cfg.gn_damping
        jac = None
        it = 0
        for it in range(cfg.gn_iters):
            if jac is None:
                jac = render_pose_jacobian(out.color, out.depth, out.alpha, self.intr, cfg.gn_alpha_min, cfg.gn_edge_ratio)
                H, g = normal_equations(res, jac, out.color, math.exp(a), cfg.exposure, cfg.w_color, cfg.w_depth,
                                        cfg.gn_delta_color, cfg.gn_delta_depth)
                g = g.to(torch.float64)
                if cfg.exposure:  # the prior pulls (a, b) towards the starting values
                    g[6] += cfg.exposure_prior * (a - exposure[0])
                    g[7] += cfg.exposure_prior * (b - exposure[1])
            step = damped_step(H, g, lam, ridge)
            if not bool(torch.isfinite(step).all()):
                break
            T_new = se3_exp(step[:6].to(dev, dt)) @ T
            a_new = a + float(step[6]) if cfg.exposure else a
            b_new = b + float(step[7]) if cfg.exposure else b
            out_new = render_from_config(gmap, self.intr, T_new, self.render_cfg, detach_gaussians=True)
            res_new = self._residuals(out_new, rgb, depth, mask, depth_mask, a_new, b_new, bias)
            loss_new = weighted_l1(res_new, cfg.w_color, cfg.w_depth)
            log.debug("frame %d GN %d: cost %.5f -> %.5f (lambda %.1e) step |v| %.2e m |w| %.2e rad, a %.4f b %.4f",
                      frame_index, it, loss, loss_new, lam, float(step[:3].norm()), float(step[3:6].norm()), a_new, b_new)
            if math.isfinite(loss_new) and loss_new < loss:
                T, a, b, out, res, loss = T_new, a_new, b_new, out_new, res_new, loss_new
                jac = None
                lam = max(lam * 0.3, 1e-9)
                if float(step[:6].abs().max()) < cfg.gn_min_step:
                    break
            else:
                lam *= 10.0
                if lam > 1e6:
                    break
        return self._accept(coarse, T, frame_index, loss_start=loss_start, loss_best=loss, iters=it + 1,
                            reliable_fraction=frac, exposure=(a, b), solver="gauss_newton"), pixels

    @torch.no_grad()
    def cost(self, gmap: GaussianMap, pixels: FinePixels, pose_c2w: Tensor, exposure: tuple[float, float]) -> float:
        """The cost (eq. (10) as :func:`weighted_l1`) of a tracked frame's ``pixels`` (:meth:`track_pixels`: the same
        pixels and bias) at another pose and exposure; either solver."""
        rgb, depth, mask, depth_mask, bias = pixels.rgb, pixels.depth, pixels.mask, pixels.depth_mask, pixels.bias
        T = inverse(pose_c2w.to(torch.float64).cpu()).to(device=gmap.device, dtype=gmap.dtype)
        out = render_from_config(gmap, self.intr, T, self.render_cfg, detach_gaussians=True)
        return weighted_l1(self._residuals(out, rgb, depth, mask, depth_mask, exposure[0], exposure[1], bias),
                           self.cfg.w_color, self.cfg.w_depth)

    def _fallback(self, coarse: Tensor, reason: str, frame_index: int, failure: bool = False, **kw) -> TrackingResult:
        if failure:
            log.warning("frame %d: fine tracking failure: %s; coarse pose kept", frame_index, reason)
        else:
            log.info("frame %d: coarse pose kept: %s", frame_index, reason)
        return TrackingResult(coarse, False, reason, failure, **kw)
