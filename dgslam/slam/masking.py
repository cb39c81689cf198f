"""The loop's motion masks (paper 3.2): a keyframe's mask from the depth warp over the mask window united with the
semantic prior (eqs. (5)-(7), :class:`dgslam.masks.MotionMaskGenerator`), and the re-judgement of earlier keyframes
when a new one arrives.

:meth:`MaskStage.refresh` changes only the loop's registry; what the front end and the map must hear of it comes
back as values (:class:`StaticRefresh`) that the loop sends down.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import torch

from dgslam.geometry.camera import Intrinsics
from dgslam.masks import MotionMaskGenerator
from dgslam.masks.config import MasksConfig
from dgslam.masks.generator import MaskResult
from dgslam.slam.frame_input import FrameInput
from dgslam.slam.keyframes import KeyframeRegistry

Tensor = torch.Tensor


@dataclass(frozen=True)
class StaticRefresh:
    """An earlier keyframe's grown motion mask: ``dynamic [H, W]`` bool (True = dynamic) at the run's resolution."""

    index: int
    dynamic: Tensor


class MaskStage:
    """Motion masks of keyframes (see the module docstring); ``seconds``: time spent here."""

    def __init__(self, cfg: MasksConfig, intr: Intrinsics, device: torch.device):
        self.cfg = cfg
        self.gen = MotionMaskGenerator(cfg, intr, device)
        self.seconds = 0.0

    def keyframe_mask(self, inp: FrameInput, pose: Tensor, keyframes: KeyframeRegistry) -> MaskResult:
        """The mask of ``inp`` at camera-to-world ``pose [4, 4]`` against the mask window (eqs. (5)-(7))."""
        t0 = time.perf_counter()
        res = self.gen.keyframe_mask(inp.depth, pose, keyframes.mask_window(), inp.semantic, key=inp.index)
        self.seconds += time.perf_counter() - t0
        return res

    def refresh(self, depth: Tensor, pose: Tensor, masks: MaskResult, keyframes: KeyframeRegistry,
                ) -> list[StaticRefresh]:
        """``masks.refresh_previous``: re-judge the keyframes of the mask window with the new keyframe (``depth``,
        ``pose``, its ``masks``) as a later associated view (the depth warp is symmetric in time: a point of keyframe
        p in front of what the new keyframe sees moved too). The first keyframe, which had no window, gets its
        depth-warp mask this way. Masks only grow (the old one stays inside the new). Updates the registry; returns
        the masks that changed, in window order."""
        if not (self.cfg.refresh_previous and self.cfg.use_depth_warp):
            return []
        t0 = time.perf_counter()
        recent = keyframes.recent()
        new_entry = (depth, pose, masks.age)
        out = []
        for p in recent:
            rp = keyframes.records[p]
            others = [(keyframes.records[q].depth, keyframes.pose(q), keyframes.records[q].age)
                      for q in recent if q != p]
            res = self.gen.keyframe_mask(rp.depth, keyframes.pose(p), others + [new_entry], key=p)
            grown = res.fused | rp.dynamic
            if torch.equal(grown, rp.dynamic):
                continue
            keyframes.grow_mask(p, grown, res.age)
            out.append(StaticRefresh(p, grown))
        self.seconds += time.perf_counter() - t0
        return out

    def state_dict(self) -> dict:
        # the generator's depth-segment cache is a pure cache (same key, same depth, same labels): not saved
        return {"seconds": self.seconds}

    def load_state_dict(self, state: dict) -> None:
        self.seconds = float(state["seconds"])
