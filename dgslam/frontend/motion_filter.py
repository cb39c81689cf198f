"""Motion filter (DROID-SLAM's ``motion_filter``): admit a frame as a keyframe candidate only after enough motion.

DROID measures the mean flow over every pixel, so in a dynamic scene people walking past a still camera admit
keyframes. With ``frontend.filter_static`` the mean is taken over the last keyframe's static cells only (its motion
mask as the front end holds it, :func:`dgslam.frontend.cells.mask_to_cells` weights): the filter then measures
the camera's motion. When fewer than ``frontend.filter_min_static`` of the keyframe's cells are static (the view
filled by movers), every pixel is used again, as DROID does.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Optional

import torch

if TYPE_CHECKING:
    from dgslam.frontend.operators.base import UpdateOperator

Tensor = torch.Tensor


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

    def admit(self, op: "UpdateOperator", last_keyframe: int, idx: int, static: Optional[Tensor] = None) -> bool:
        """Both frames must already be added to ``op``; ``static [h, w]``: the last keyframe's static cell weights
        (None = every pixel counts). Remembers the measured flow in ``last_flow``."""
        frac = 0.0 if static is None else float(static.to(torch.float64).mean())  # weights >= 0: 0 = none static
        if frac > 0 and frac >= self.min_static:
            self.last_flow = float(op.mean_flow(last_keyframe, idx, weight=static))
        else:
            self.last_flow = float(op.mean_flow(last_keyframe, idx))
        return self.last_flow > self.thresh

    def state_dict(self) -> dict:
        """``last_flow``: the flow the last :meth:`admit` measured (working-res px); the thresholds come from the config."""
        return {"last_flow": float(self.last_flow)}

    def load_state_dict(self, state: dict) -> None:
        self.last_flow = float(state["last_flow"])
