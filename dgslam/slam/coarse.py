"""The coarse start without the front end (``frontend.enabled: false``): a constant-velocity motion model."""
from __future__ import annotations

import torch

from dgslam.geometry.se3 import extrapolate_constant_velocity, orthonormalize

Tensor = torch.Tensor


class ConstantVelocity:
    """Predicts ``T_k = T_{k-1} (T_{k-2}^-1 T_{k-1})`` from the last two camera-to-world poses (identity at the start).

    Poses are kept on SE(3) (:func:`orthonormalize` on the way in and out): the extrapolation amplifies any drift of
    the rotation blocks off SO(3) geometrically (float32 refinements feed it), which blew the trajectory up within
    ~30 frames of fine-only tracking.
    """

    def __init__(self):
        self.prev: Tensor | None = None
        self.last: Tensor | None = None

    def predict(self) -> Tensor:
        """``[4, 4]`` float64 camera-to-world prediction for the next frame."""
        if self.last is None:
            return torch.eye(4, dtype=torch.float64)
        if self.prev is None:
            return self.last.clone()
        return extrapolate_constant_velocity(self.prev, self.last)

    def update(self, pose_c2w: Tensor) -> None:
        """Record the pose finally used for the frame just tracked."""
        self.prev, self.last = self.last, orthonormalize(pose_c2w.detach().to(torch.float64).cpu().clone())
