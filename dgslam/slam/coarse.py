"""The coarse tracker without the front end (``frontend.enabled: false``): a constant-velocity motion model.

:class:`ConstantVelocityTracker` implements the front end's :class:`~dgslam.frontend.interface.CoarseTracker`
interface, so the loop has one step path: it predicts each frame's pose, every ``tracking.keyframe_every``-th frame is
a keyframe, and fine tracking refines every frame (``fine_every_frame``), whose final pose comes back by
:meth:`commit`. It has no keyframe window, no flow evidence and nothing to undo.
"""
from __future__ import annotations

from typing import Callable, Iterable, Optional

import torch

from dgslam.data.frame import Frame
from dgslam.frontend.interface import CoarseResult, KeyframeUpdate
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


class ConstantVelocityTracker:
    """The constant-velocity coarse tracker (module docstring); ``keyframe_every``: ``tracking.keyframe_every``."""

    fine_every_frame = True  # the map refines every frame's pose (there is no trajectory filler)
    checks_coarse_pose = False  # the loop checks the refined pose; there is nothing to undo

    STATE_VERSION = 1

    def __init__(self, keyframe_every: int):
        self.every = max(1, int(keyframe_every))
        self.model = ConstantVelocity()
        self.frames = 0  # frames committed so far (the position of the next one)

    def track(self, frame: Frame, static: Optional[Tensor] = None, *, undoable: bool = False) -> CoarseResult:
        return CoarseResult(int(frame.index), self.model.predict(), self.frames % self.every == 0, False, {})

    def complete_keyframe(self, index: int, static: Optional[Tensor]) -> CoarseResult:
        raise RuntimeError("ConstantVelocityTracker.complete_keyframe: its keyframes never wait for a mask")

    def apply(self, update: KeyframeUpdate) -> None:
        """Nothing to update: the model keeps no keyframes."""

    def commit(self, index: int, pose_c2w: Tensor) -> None:
        """Frame ``index``'s final pose: the motion model's next step."""
        self.model.update(pose_c2w)
        self.frames += 1

    def flow_cost(self, index: int, pose_c2w: Optional[Tensor] = None) -> float:
        return float("nan")  # no flow evidence

    def undo_last(self) -> dict[int, Tensor]:
        raise RuntimeError("ConstantVelocityTracker.undo_last: nothing to undo (checks_coarse_pose is False)")

    def relocalise(self, frame: Frame, pose_c2w: Tensor, static: Optional[Tensor] = None) -> CoarseResult:
        """Start again from rest at ``pose_c2w`` (which comes back by :meth:`commit`)."""
        self.model = ConstantVelocity()
        return CoarseResult(int(frame.index), pose_c2w, True, False, {})

    def finish(self, frames: Optional[Iterable[Frame]], static_of: Optional[Callable], threads: int
               ) -> tuple[Optional[Tensor], int]:
        return None, 0  # the online poses are final

    def state_dict(self) -> dict:
        return {"version": self.STATE_VERSION, "prev": self.model.prev, "last": self.model.last, "frames": self.frames}

    def load_state_dict(self, state: dict) -> None:
        if state.get("version") != self.STATE_VERSION:
            raise ValueError(f"constant-velocity tracker state of version {state.get('version')}; this dgslam reads "
                             f"version {self.STATE_VERSION}")
        self.model.prev, self.model.last, self.frames = state["prev"], state["last"], int(state["frames"])
