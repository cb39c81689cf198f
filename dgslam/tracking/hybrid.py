"""The hybrid pose optimisation (paper section 3.3): the coarse pose of a keyframe from the front end's masked BA,
refined against the Gaussian map (fine tracking, eqs. (9)-(10): opacity-reliable static pixels, the L1 colour and
depth loss), and the choice between the two.

:meth:`HybridRefiner.refine` does the three steps of a keyframe's coarse-to-fine pass:

1. fine tracking from the coarse pose (:class:`dgslam.tracking.fine.FineTracker`);
2. with ``tracking.fusion: evidence``, the evidence fusion along the geodesic from the coarse pose (t = 0) to the fine
   one (t = 1): the largest ``t`` of ``0, 1/n, ..., 1`` (``n = tracking.fusion_steps``) at which the front end's
   weighted flow residual on the keyframe is at most ``1 + tracking.fusion_flow_tolerance`` times its value at the
   coarse pose and the map's cost is below its coarse value (no flow evidence: the map decides, t = 1);
3. the decision to write the result back into the coarse tracker (:attr:`Refined.write_back`: the fine pose was
   accepted), which the loop sends down as a keyframe update.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable, Optional

import torch

from dgslam.gaussians.map import GaussianMap
from dgslam.geometry import se3
from dgslam.mapping.keyframe import downscale_images
from dgslam.tracking.config import TrackingConfig
from dgslam.tracking.fine import FinePixels, FineTracker, TrackingResult

Tensor = torch.Tensor


@dataclass(frozen=True)
class Refined:
    """A keyframe's pose after the coarse-to-fine pass: ``tracking`` (its ``pose_c2w`` is the pose to use, its
    ``fusion_t`` where on the geodesic it was taken); ``write_back``: the fine pose was accepted, so the coarse
    tracker and the motion mask take the new pose."""

    tracking: TrackingResult
    prior_info: Optional[Tensor] = None  # [6, 6]: the pose is a prior of the coarse tracker's later BAs (geometry.prior_weight)

    @property
    def pose(self) -> Tensor:
        return self.tracking.pose_c2w

    @property
    def write_back(self) -> bool:
        return self.tracking.refined


class HybridRefiner:
    """Fine tracking and the evidence fusion (module docstring); ``seconds``: the time spent here."""

    def __init__(self, cfg: TrackingConfig, tracker: FineTracker):
        self.cfg = cfg
        self.tracker = tracker
        self.seconds = 0.0

    def state_dict(self) -> dict:
        return {"seconds": self.seconds}  # it keeps nothing else between calls

    def load_state_dict(self, state: dict) -> None:
        self.seconds = float(state["seconds"])

    def fine(self, index: int, rgb: Tensor, depth: Tensor, static: Tensor, pose: Tensor, gmap: GaussianMap,
             exposure: tuple[float, float], depth_bias: float) -> tuple[TrackingResult, FinePixels | None]:
        """Fine tracking of frame ``index`` (run resolution: rgb ``[3, H, W]``, depth ``[H, W]``, static ``[H, W]``)
        from camera-to-world ``pose`` against ``gmap`` at ``tracking.downscale``."""
        t0 = time.perf_counter()
        r, d, s = downscale_images(rgb, depth, static, self.cfg.downscale)
        out = self.tracker.track_pixels(gmap, r, d, s, pose, frame_index=index, exposure=exposure, depth_bias=depth_bias)
        self.seconds += time.perf_counter() - t0
        return out

    def refine(self, index: int, rgb: Tensor, depth: Tensor, static: Tensor, coarse: Tensor, gmap: GaussianMap,
               exposure: tuple[float, float], depth_bias: float, flow_cost: Callable[[int, Tensor], float]) -> Refined:
        """Steps 1-3 of the module docstring for keyframe ``index`` at coarse camera-to-world ``coarse [4, 4]``;
        ``flow_cost(index, pose)``: the coarse tracker's flow residual on the keyframe at ``pose`` (NaN: none)."""
        tracking, pixels = self.fine(index, rgb, depth, static, coarse, gmap, exposure, depth_bias)
        if tracking.refined and self.cfg.fusion == "evidence":
            self._fuse(index, coarse, tracking, pixels, gmap, flow_cost)
        return Refined(tracking)

    def _fuse(self, index: int, coarse: Tensor, tracking: TrackingResult, pixels: FinePixels, gmap: GaussianMap,
              flow_cost: Callable[[int, Tensor], float]) -> None:
        """Step 2: sets ``tracking.fusion_t`` and moves ``tracking.pose_c2w`` back along the geodesic."""
        cfg = self.cfg
        t0 = time.perf_counter()
        fine = tracking.pose_c2w
        xi = se3.se3_log(fine @ se3.inverse(coarse))  # left increment, world frame: P(t) = exp(t xi) coarse
        f0 = flow_cost(index, coarse)
        best_t = 1.0  # no flow evidence on this keyframe: the map decides
        if math.isfinite(f0) and f0 > 0:
            m0 = self.tracker.cost(gmap, pixels, coarse, tracking.exposure)
            n = max(1, cfg.fusion_steps)
            best_t = 0.0
            for i in range(n, 0, -1):  # from the fine pose back towards the coarse one
                t = i / n
                P = fine if i == n else se3.orthonormalize(se3.se3_exp(t * xi) @ coarse)
                if (flow_cost(index, P) <= (1.0 + cfg.fusion_flow_tolerance) * f0
                        and self.tracker.cost(gmap, pixels, P, tracking.exposure) < m0):
                    best_t = t
                    break
        tracking.fusion_t = best_t
        if best_t < 1.0:
            tracking.pose_c2w = coarse.clone() if best_t == 0.0 else se3.orthonormalize(se3.se3_exp(best_t * xi) @ coarse)
        self.seconds += time.perf_counter() - t0
