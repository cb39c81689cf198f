"""Motion filter (DROID-SLAM's ``motion_filter``): admit a frame as a keyframe candidate only after enough motion.

DROID measures the mean flow over every pixel, so in a dynamic scene people walking past a still camera admit
keyframes. With ``frontend.filter_static`` the mean is taken over the last keyframe's static cells only (its motion
mask as the front end holds it, :func:`dgslam.frontend.factor_graph.mask_to_cells` weights): the filter then measures
the camera's motion. When fewer than ``frontend.filter_min_static`` of the keyframe's cells are static (the view
filled by movers), every pixel is used again, as DROID does.
"""
from __future__ import annotations

from typing import Optional

import torch
import torch.nn.functional as F

from dgslam.frontend.update import UpdateOperator

Tensor = torch.Tensor


def cell_weighted_mean(mag: Tensor, weight: Optional[Tensor]) -> float:
    """Mean of ``mag [h * k, w * k]`` (per-pixel flow magnitudes at ``k`` pixels per 1/8-grid cell, ``k >= 1``)
    weighted by ``weight [h, w]`` (cell weights >= 0; each cell's weight spread over its k x k pixels); ``None`` or
    an all-zero weight = the plain mean."""
    mag = mag.to(torch.float64)
    if weight is None:
        return float(mag.mean())
    w = weight.to(device=mag.device, dtype=torch.float64)
    kh, kw = mag.shape[0] // w.shape[0], mag.shape[1] // w.shape[1]
    if kh < 1 or kw < 1 or kh * w.shape[0] != mag.shape[0] or kw * w.shape[1] != mag.shape[1]:
        raise ValueError(f"cell_weighted_mean: flow {tuple(mag.shape)} is not a whole multiple of the cell grid "
                         f"{tuple(w.shape)}")
    cell_mag = F.avg_pool2d(mag[None, None], (kh, kw))[0, 0]  # [h, w] the mean magnitude of each cell's pixels
    total = float(w.sum())
    if total <= 0:
        return float(mag.mean())
    return float((cell_mag * w).sum() / total)


class MotionFilter:
    """Admits frame ``idx`` when the mean optical flow from the last keyframe exceeds ``thresh``.

    Args:
        thresh: working-resolution pixels (``frontend.filter_thresh``).
        min_static: with a static weight given to :meth:`admit`, the least mean cell weight (the keyframe's static
            fraction) for the mean to be taken over static cells only (``frontend.filter_min_static``).
    """

    def __init__(self, thresh: float, min_static: float = 0.0):
        self.thresh = float(thresh)
        self.min_static = float(min_static)
        self.last_flow = 0.0

    def admit(self, op: UpdateOperator, last_keyframe: int, idx: int, static: Optional[Tensor] = None) -> bool:
        """Both frames must already be added to ``op``; ``static [h, w]``: the last keyframe's static cell weights
        (None = every pixel counts). Remembers the measured flow in ``last_flow``."""
        frac = 0.0 if static is None else float(static.to(torch.float64).mean())  # weights >= 0: 0 = none static
        if frac > 0 and frac >= self.min_static:
            self.last_flow = float(op.mean_flow(last_keyframe, idx, weight=static))
        else:
            self.last_flow = float(op.mean_flow(last_keyframe, idx))
        return self.last_flow > self.thresh
