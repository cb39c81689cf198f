"""What the SLAM loop and a coarse tracker say to each other (:class:`CoarseTracker`): typed results going up,
typed keyframe updates going down. Implemented by the front end (:class:`dgslam.frontend.frontend.Frontend`) and by
the loop's constant-velocity mode (:class:`dgslam.slam.coarse.ConstantVelocityTracker`).

A keyframe's tracking is two calls: :meth:`CoarseTracker.track` stops after its first BA round and says it
``needs_mask``; :meth:`CoarseTracker.complete_keyframe` takes the motion mask judged at that pose and finishes it.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterable, Optional, Protocol, runtime_checkable

import torch

from dgslam.data.frame import Frame

Tensor = torch.Tensor


@dataclass(frozen=True)
class CoarseResult:
    """What one call of the coarse tracker says about a frame."""

    index: int  # Frame.index
    pose_c2w: Tensor  # [4, 4] float64 on the host (cpu): the frame's camera-to-world pose now
    is_keyframe: bool
    needs_mask: bool  # a new keyframe stopped after its first BA round: call complete_keyframe next
    window: dict[int, Tensor]  # every keyframe in the window (keyframe_ids(), oldest first) -> [4, 4] float64 cpu c2w pose after this call
    dropped: tuple[int, ...] = ()  # keyframes this call removed as redundant
    mean_flow: float = 0.0  # motion-filter flow to the last keyframe (working-res px)


@dataclass(frozen=True)
class KeyframeUpdate:
    """A change to one keyframe from outside the front end (fine tracking, the mask stage, the map)."""

    index: int
    pose_c2w: Optional[Tensor] = None  # [4, 4] the keyframe's new camera-to-world pose
    static: Optional[Tensor] = None  # [H, W] its static mask (1 static)
    prior_info: Optional[Tensor] = None  # [6, 6] with pose_c2w: that pose becomes a prior of every later BA with this information on the left twist of the world-to-camera pose (BA units)


@runtime_checkable
class CoarseTracker(Protocol):
    """The coarse tracking the SLAM loop drives (:class:`Frontend`; the loop's constant-velocity mode).

    ``fine_every_frame``: the loop refines every frame against the map (True), or keyframes only.
    ``checks_coarse_pose``: the loop checks the coarse pose (and fine tracking's reliable fraction) and undoes the
    frame here on failure (True), or checks the refined pose (nothing to undo). ``commit``: the pose the loop finally
    used for a frame. ``finish`` may return ``(None, 0)``: the loop's online poses are final."""

    fine_every_frame: bool
    checks_coarse_pose: bool

    def track(self, frame: Frame, static: Optional[Tensor] = None, *, undoable: bool = False) -> CoarseResult: ...
    def complete_keyframe(self, index: int, static: Optional[Tensor]) -> CoarseResult: ...
    def apply(self, update: KeyframeUpdate) -> None: ...
    def flow_cost(self, index: int, pose_c2w: Optional[Tensor] = None) -> float: ...
    def undo_last(self) -> dict[int, Tensor]: ...
    def relocalise(self, frame: Frame, pose_c2w: Tensor, static: Optional[Tensor] = None) -> CoarseResult: ...
    def commit(self, index: int, pose_c2w: Tensor) -> None: ...
    def finish(self, frames: Optional[Iterable[Frame]], static_of: Optional[Callable[[Frame], Optional[Tensor]]],
               threads: int) -> tuple[Optional[Tensor], int]: ...
    def state_dict(self) -> dict: ...
    def load_state_dict(self, state: dict) -> None: ...
