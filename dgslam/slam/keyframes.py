"""The loop's keyframe registry: the full-resolution record of every keyframe, read by the motion masks (the mask
window), the tracking-loss checks and the outputs. The loop is its only writer.

A keyframe's pose has one owner at a time. While the keyframe is in the front end's window the front end owns it: the
registry holds the window's poses as the front end last reported them (:meth:`observe`, from every coarse result)
and reads them from there. When the loop hands the poses on to the map (:meth:`settle`) the registered keyframes of
the window take those values as their own, and they keep the last value so settled once they leave the window.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import torch

from dgslam.utils import packed

Tensor = torch.Tensor


@dataclass
class LoopKeyframe:
    """One keyframe at the run's resolution ``H x W``.

    pose ``[4, 4]`` float64 camera-to-world (host) as last settled; dynamic ``[H, W]`` bool fused motion mask
    (True = dynamic, only grows); depth ``[H, W]`` metres, grey ``[H, W]`` and age ``[H, W]`` int64 label ages
    (:class:`dgslam.masks.generator.MaskResult`) are kept only while the keyframe is in the mask window (None after).
    """

    index: int
    pose: Tensor
    dynamic: Tensor
    depth: Optional[Tensor]
    grey: Optional[Tensor]
    age: Optional[Tensor]


class KeyframeRegistry:
    """The keyframes in order, with the mask window's images (``window`` keyframes: ``masks.window``)."""

    def __init__(self, window: int):
        self.window = int(window)
        self.order: list[int] = []
        self.records: dict[int, LoopKeyframe] = {}
        self.live: dict[int, Tensor] = {}  # the front end's window as last reported: index -> [4, 4] pose

    def __len__(self) -> int:
        return len(self.order)

    def __contains__(self, index: int) -> bool:
        return index in self.records

    # ------------------------------------------------------------------ reads
    def pose(self, index: int) -> Tensor:
        """``[4, 4]`` camera-to-world pose of keyframe ``index``: the front end's while it is in its window."""
        live = self.live.get(index)
        return self.records[index].pose if live is None else live

    def last(self) -> Optional[LoopKeyframe]:
        return self.records[self.order[-1]] if self.order else None

    def recent(self) -> list[int]:
        """The keyframes of the mask window, oldest first."""
        return self.order[-self.window:]

    def mask_window(self) -> list[tuple[Tensor, Tensor, Tensor]]:
        """``[(depth, pose, age), ...]`` of the mask window, oldest first (the depth warp's associated keyframes)."""
        return [(self.records[p].depth, self.pose(p), self.records[p].age) for p in self.recent()]

    def depth_views(self, n: int) -> list[tuple[Tensor, Tensor, Tensor]]:
        """``[(depth, static, pose), ...]`` of the last ``n`` keyframes of the mask window (oldest first): their
        sensor depth, ``~dynamic`` and current pose (the geometric alignment's ``geometry.model: keyframes``)."""
        return [(self.records[p].depth, ~self.records[p].dynamic, self.pose(p)) for p in self.recent()[-n:]
                if n > 0 and self.records[p].depth is not None]

    def dynamic(self, index: int) -> Tensor:
        return self.records[index].dynamic

    def dynamic_masks(self) -> dict[int, Tensor]:
        return {k: self.records[k].dynamic for k in self.order}

    def settled_poses(self) -> dict[int, Tensor]:
        return {k: self.records[k].pose for k in self.order}

    # ------------------------------------------------------------------ writes
    def observe(self, window: dict[int, Tensor]) -> None:
        """The front end's window poses of its latest result (replaces the previous report)."""
        self.live = dict(window)

    def forget_live(self, index: int) -> None:
        """The loop gave keyframe ``index`` a pose of its own: the front end's last report of it is out of date."""
        self.live.pop(index, None)

    def settle(self) -> dict[int, Tensor]:
        """Registered keyframes of the front end's window take its poses; returns them (the map's pose update)."""
        moved = {}
        for k in self.order:
            if k in self.live:
                self.records[k].pose = self.live[k]
                moved[k] = self.live[k]
        return moved

    def add(self, record: LoopKeyframe) -> None:
        """A new keyframe; the images of keyframes that left the mask window are dropped."""
        self.order.append(record.index)
        self.records[record.index] = record
        for p in self.order[: -self.window - 1]:
            r = self.records[p]
            r.depth = r.grey = r.age = None

    def grow_mask(self, index: int, dynamic: Tensor, age: Tensor) -> None:
        """Keyframe ``index``'s re-judged mask (already united with the old one) and label ages."""
        r = self.records[index]
        r.dynamic = dynamic
        old = r.age
        r.age = torch.where((old >= 0) & ((age < 0) | (old < age)), old, age)

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        recs = [self.records[k] for k in self.order]
        return {"order": list(self.order),
                "poses": packed.pack_tensors([r.pose for r in recs]),
                "dynamic": [r.dynamic for r in recs],
                "images": {r.index: (r.depth, r.grey, r.age) for r in recs if r.depth is not None},
                "live": dict(self.live)}

    def load_state_dict(self, state: dict) -> None:
        self.order = [int(k) for k in state["order"]]
        poses = packed.unpack_tensors(state["poses"])
        images = state["images"]
        self.records = {}
        for k, P, dyn in zip(self.order, poses, state["dynamic"]):
            depth, grey, age = images.get(k, (None, None, None))
            self.records[k] = LoopKeyframe(k, P, dyn, depth, grey, age)
        self.live = dict(state["live"])
