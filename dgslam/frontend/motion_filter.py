"""Motion filter (DROID-SLAM's ``motion_filter``): admit a frame as a keyframe candidate only after enough motion."""
from __future__ import annotations

from dgslam.frontend.update import UpdateOperator


class MotionFilter:
    """Admits frame ``idx`` when the mean optical flow from the last keyframe exceeds ``thresh``.

    Args:
        thresh: working-resolution pixels (``frontend.filter_thresh``).
    """

    def __init__(self, thresh: float):
        self.thresh = float(thresh)
        self.last_flow = 0.0

    def admit(self, op: UpdateOperator, last_keyframe: int, idx: int) -> bool:
        """Both frames must already be added to ``op``; remembers the measured flow in ``last_flow``."""
        self.last_flow = float(op.mean_flow(last_keyframe, idx))
        return self.last_flow > self.thresh
