"""The loop's wiring (dgslam/slam/system.py) with a scripted coarse tracker: what goes down to the tracker and to the
map side, and which pose the registry reads for a keyframe (the tracker's while it is in its window)."""
from __future__ import annotations

import numpy as np
import torch

from dgslam.data.frame import Frame
from dgslam.frontend.interface import CoarseResult, KeyframeUpdate
from dgslam.geometry import se3
from dgslam.slam.config import load_slam_config
from dgslam.slam.system import DGSLAM
from tests.test_masks import INTR, WALL, pose, render


def _frame(k: int) -> Frame:
    d = render(pose(), [WALL]).numpy().astype(np.float32)
    rgb = np.full((INTR.height, INTR.width, 3), 0.5, np.float32)
    rgb[..., 0] = np.linspace(0, 1, INTR.width)[None]
    return Frame(index=k, timestamp=float(k), rgb=rgb, depth=d, intrinsics=INTR)


def _pose(x: float) -> torch.Tensor:
    return se3.se3_exp(torch.tensor([x, 0, 0, 0, 0, 0], dtype=torch.float64))


class ScriptedTracker:
    """Every frame a keyframe that stops for its mask; the window holds every keyframe, and each BA round moves
    all of them by 1 mm along x (so the tracker's window poses differ from what the loop registered)."""

    fine_every_frame = False
    checks_coarse_pose = True

    def __init__(self):
        self.poses: dict[int, torch.Tensor] = {}
        self.calls: list = []

    def _round(self):
        for k in self.poses:
            self.poses[k] = _pose(0.001) @ self.poses[k]

    def _result(self, index, needs_mask):
        return CoarseResult(index, self.poses[index].clone(), True, needs_mask,
                            {k: P.clone() for k, P in self.poses.items()})

    def track(self, frame, static=None, *, undoable=False):
        self.calls.append(("track", frame.index))
        self.poses[frame.index] = _pose(0.01 * frame.index)
        self._round()
        return self._result(frame.index, True)

    def complete_keyframe(self, index, static):
        self.calls.append(("complete", index, None if static is None else bool(static.all())))
        self._round()
        return self._result(index, False)

    def apply(self, update: KeyframeUpdate):
        self.calls.append(("apply", update.index, update.pose_c2w is not None, update.static is not None))

    def commit(self, index, pose):
        self.calls.append(("commit", index))

    def flow_cost(self, index, pose=None):
        return float("nan")

    def undo_last(self):
        raise AssertionError("nothing fails here")

    def relocalise(self, frame, pose, static=None):
        raise AssertionError("nothing fails here")

    def finish(self, frames, static_of, threads):
        return torch.stack([self.poses[k] for k in sorted(self.poses)]), 0

    def state_dict(self):
        return {}

    def load_state_dict(self, state):
        pass


def test_the_loop_talks_to_the_tracker_and_the_map_by_values():
    cfg = load_slam_config(None, ["tracking.enabled=false", "mapping.iters=1", "mapping.first_iters=1",
                                  "mapping.downscale=1", "recovery.enabled=false", "masks.segment_fill=false"])
    tracker = ScriptedTracker()
    slam = DGSLAM(cfg, INTR, torch.device("cpu"), frontend_factory=lambda *a: tracker)
    for k in range(3):
        slam.step(_frame(k))
    # a keyframe's tracking is two calls with its mask in between, then the committed pose comes back
    assert tracker.calls[:3] == [("track", 0), ("complete", 0, True), ("commit", 0)]
    assert [c[0] for c in tracker.calls].count("complete") == 3
    # the registry reads a window keyframe's pose from the tracker's last report; the map got the settled poses
    live = tracker.poses
    for k in range(3):
        assert torch.equal(slam.keyframes.pose(k), live[k])
    settled = slam.keyframe_poses()
    assert torch.equal(settled[0], tracker_pose_at_settle(0, 6))  # settled when keyframe 2 arrived (2 rounds a frame)
    assert torch.equal(settled[2], tracker_pose_at_settle(2, 2))  # registered with its completed pose, not settled since
    view = slam.map_view()
    assert torch.equal(view.mapper.keyframes.meta(0).pose_c2w, settled[0])
    res = slam.finish()
    assert res.poses.shape == (3, 4, 4) and res.keyframe_indices == [0, 1, 2]


def tracker_pose_at_settle(k: int, rounds_after_creation: int) -> torch.Tensor:
    """Keyframe ``k``'s pose after ``rounds_after_creation`` BA rounds of the scripted tracker."""
    P = _pose(0.01 * k)
    for _ in range(rounds_after_creation):
        P = _pose(0.001) @ P
    return P
