"""The SLAM loop's use of the motion masks: earlier keyframes re-judged against later ones (masks.refresh_previous)."""
from __future__ import annotations

import numpy as np
import torch

from dgslam.data.frame import Frame
from dgslam.slam.config import load_slam_config
from dgslam.slam.system import DGSLAM
from tests.test_masks import INTR, WALL, pose, render

BOX_A = (1.5, -0.6, -0.2, -0.3, 0.3)
BOX_B = (1.5, 0.3, 0.7, -0.3, 0.3)


def _frame(k: int, rects) -> Frame:
    d = render(pose(), rects).numpy().astype(np.float32)
    rgb = np.full((INTR.height, INTR.width, 3), 0.5, np.float32)
    rgb[..., 0] = np.linspace(0, 1, INTR.width)[None]  # some texture for the mapper
    return Frame(index=k, timestamp=float(k), rgb=rgb, depth=d, intrinsics=INTR)


def _run(refresh: bool) -> DGSLAM:
    cfg = load_slam_config(None, [
        "frontend.enabled=false", "tracking.enabled=false", "tracking.keyframe_every=1", "mapping.iters=1",
        "mapping.downscale=1", "masks.segment_fill=false", f"masks.refresh_previous={str(refresh).lower()}",
    ])
    slam = DGSLAM(cfg, INTR, torch.device("cpu"))
    slam.step(_frame(0, [WALL, BOX_A]))
    slam.step(_frame(1, [WALL, BOX_B]))
    slam.sync()  # the mapper is read below
    return slam


def test_first_keyframe_gets_its_mask_from_the_next_one():
    box_a = render(pose(), [BOX_A]) > 0
    box_b = render(pose(), [BOX_B]) > 0
    off, on = _run(False), _run(True)
    # keyframe 1 is judged against keyframe 0 either way: the box where it is now
    assert torch.equal(on.dynamic_mask(1), box_b) and torch.equal(off.dynamic_mask(1), box_b)
    # keyframe 0 had no window when it was made; re-judged against keyframe 1 it finds the box where it was
    assert not off.dynamic_mask(0).any()
    assert torch.equal(on.dynamic_mask(0), box_a)
    # the mapper's copy of keyframe 0 follows
    assert torch.equal(on.map_view().mapper.keyframes[0].static, ~box_a)
