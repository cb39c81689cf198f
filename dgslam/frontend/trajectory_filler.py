"""Poses of the frames that are not (or no longer) keyframes.

Every such frame is *anchored* to a keyframe: when it is tracked, a pose-only bundle adjustment
against its keyframe's cells and inverse depths places it (DROID-SLAM's trajectory filler does
the same against the keyframes after the run; here it is done online, because the SLAM loop
needs every frame's pose at once). The anchor stores the relative pose
``G_frame @ G_anchor^-1``; the final pose composes it with the anchor keyframe's final pose, so
later keyframe refinement (window BA, global BA) carries the frame along rigidly. A keyframe
removed as redundant is re-anchored to the keyframe before it the same way; anchors chain.

Why relative motion rather than interpolation between keyframes: the frame's own flow was
measured against its keyframe (a real observation); interpolation would discard it and is wrong
for the rotation-dominant, non-uniform motion of hand-held sequences (TUM fr1/rpy).

After the run, :class:`TrajectoryFiller` places every non-keyframe once more against its keyframe's final pose,
depths and mask (DROID-SLAM's filler), by one thread or several (the same result).
"""
from __future__ import annotations

import queue
import threading
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable, Iterable, Optional

import numpy as np
import torch

from dgslam.data.frame import Frame
from dgslam.frontend.cells import CellGrid
from dgslam.frontend.operators.base import SharesFrames, UpdateOperator
from dgslam.geometry import se3
from dgslam.utils.threads import set_torch_threads

if TYPE_CHECKING:
    from dgslam.frontend.keyframe_window import KeyframeWindow

Tensor = torch.Tensor


@dataclass
class Anchor:
    keyframe: int  # frame index of the anchor keyframe (may itself be anchored)
    rel_cw: Tensor  # [4, 4] G_frame @ G_anchor^-1 (world-to-camera poses), float64


def anchor_of(pose_cw: Tensor, anchor_pose_cw: Tensor, keyframe: int) -> Anchor:
    """Anchor a frame with world-to-camera pose ``pose_cw`` to keyframe ``keyframe`` (pose ``anchor_pose_cw``)."""
    return Anchor(keyframe=keyframe, rel_cw=pose_cw @ se3.inverse(anchor_pose_cw))


def resolve_pose(frame: int, keyframe_poses: dict[int, Tensor], anchors: dict[int, Anchor]) -> Tensor:
    """World-to-camera pose of ``frame`` from the keyframe poses and the anchor chain."""
    chain = []
    f = frame
    while f not in keyframe_poses:
        if f not in anchors:
            raise KeyError(f"frame {frame}: neither a keyframe nor anchored (chain {chain})")
        a = anchors[f]
        chain.append(a.rel_cw)
        f = a.keyframe
        if len(chain) > len(anchors) + 1:
            raise RuntimeError(f"frame {frame}: anchor cycle")
    G = keyframe_poses[f]
    for rel in reversed(chain):
        G = rel @ G
    return G


def pack_anchors(anchors: dict[int, Anchor]) -> dict:
    """The anchors as three arrays (a checkpoint's cost must not grow with the run): ``frames``, ``keyframes``
    [n] int64 and ``rel_cw`` [n, 4, 4] (None when n == 0), in the dict's order."""
    rels = [a.rel_cw for a in anchors.values()]
    return {"frames": np.asarray(list(anchors), dtype=np.int64),
            "keyframes": np.asarray([a.keyframe for a in anchors.values()], dtype=np.int64),
            "rel_cw": torch.stack([r.detach() for r in rels]) if rels else None}


def unpack_anchors(state: dict) -> dict[int, Anchor]:
    """The inverse of :func:`pack_anchors` (each pose a fresh tensor)."""
    rels = [] if state["rel_cw"] is None else [r.clone() for r in state["rel_cw"].unbind(0)]
    return {int(f): Anchor(int(k), r) for f, k, r in zip(state["frames"].tolist(), state["keyframes"].tolist(), rels)}


# (frame index, image [3, H, W], depth [H, W], static cells [h, w]) of a frame to place
_Item = tuple[int, Tensor, Tensor, Tensor]


class TrajectoryFiller:
    """Re-places every tracked non-keyframe against the surviving keyframe before it (a second pass over the frames).

    Online, a frame was placed against the keyframe before it with that keyframe's mask and pose of the moment; the
    first keyframes in particular had no motion mask yet. Here each such frame is placed again by the same pose-only
    BA (``place``) against its keyframe's final pose, depths and (re-judged) mask, starting from its current pose,
    and re-anchored there (``anchors`` is updated in place).

    Args:
        window: the front end's keyframes (final by now); ``tracked``: every tracked frame, in order; ``op``: the
            front end's update operator (it holds the ``window.in_op`` keyframes); ``grid``: the frames' tensors and
            static cells; ``place(op, idx, keyframe, init_cw, cells) -> pose_cw``: the pose-only BA.
    """

    def __init__(self, window: "KeyframeWindow", anchors: dict[int, Anchor], tracked: list[int], op: UpdateOperator,
                 grid: CellGrid, place: Callable[[UpdateOperator, int, int, Tensor, Tensor], Tensor]):
        self.window, self.anchors, self.tracked, self.op = window, anchors, tracked, op
        self.grid, self.place = grid, place

    def refill(self, frames: Iterable[Frame], static_of: Optional[Callable[[Frame], Optional[Tensor]]] = None,
               threads: int = 1) -> int:
        """Re-place the frames; returns how many.

        ``frames`` must hold the tracked frames in order (others are skipped); ``static_of(frame)`` gives a frame's
        own [H, W] static mask (None = all static). ``threads > 1`` with an operator that :class:`SharesFrames`: the
        runs of frames between two keyframes are placed by that many threads, each with its own operator. A frame's
        placement depends only on its keyframe (final by now) and its own data, so the result is that of one thread.
        """
        parallel = threads > 1 and isinstance(self.op, SharesFrames)
        self._kposes = self.window.poses_cw()
        kf_set, tracked = set(self.window.order), set(self.tracked)
        runs = _Parallel(self, threads) if parallel else _Serial(self)
        with runs:
            for frame in frames:
                idx = int(frame.index)
                if idx not in tracked:
                    continue
                if idx in kf_set:
                    runs.keyframe(idx, frame)
                elif runs.anchor is not None:
                    image, depth = self.grid.tensors(frame)
                    runs.frame((idx, image, depth, self.grid.static_cells(None if static_of is None else static_of(frame), idx)))
        return runs.count

    def _place_all(self, op: UpdateOperator, anchor: int, items: list[_Item], start_pose: Callable[[int], Tensor]) -> int:
        """Place ``items`` against keyframe ``anchor`` (in ``op``), each from ``start_pose(idx)``, and anchor them."""
        for idx, image, depth, mask in items:
            init = start_pose(idx)
            op.add_frame(idx, image, depth)
            pose = self.place(op, idx, anchor, init, mask)
            op.remove_frame(idx)
            self.anchors[idx] = anchor_of(pose, self.window.kf[anchor].pose_cw, anchor)
        return len(items)

    def _resolve(self, idx: int) -> Tensor:
        return resolve_pose(idx, self._kposes, self.anchors)


class _Serial:
    """One thread, the front end's own operator: a keyframe it no longer holds is added back while it anchors."""

    def __init__(self, filler: TrajectoryFiller):
        self.f, self.anchor, self.count = filler, None, 0
        self.added: list[int] = []  # keyframes this pass put back into the operator

    def __enter__(self) -> "_Serial":
        return self

    def keyframe(self, idx: int, frame: Frame) -> None:
        f = self.f
        if idx not in f.window.in_op:
            image, depth = f.grid.tensors(frame)
            f.op.add_frame(idx, image, depth)
            self.added.append(idx)
        for k in [a for a in self.added if a != idx]:  # only the current anchor is needed
            f.op.remove_frame(k)
            self.added.remove(k)
        self.anchor = idx

    def frame(self, item: _Item) -> None:
        self.count += self.f._place_all(self.f.op, self.anchor, [item], self.f._resolve)

    def __exit__(self, *exc) -> None:
        for k in self.added:
            self.f.op.remove_frame(k)


class _Parallel:
    """``threads`` threads, one job per run of frames after a keyframe, each job with an operator of its own
    (``spawn``) that adopts the keyframe from the front end's (at most 2 x threads jobs wait, so memory stays bounded).

    A frame's start pose follows its anchor chain, which can pass through an earlier frame that this pass re-places
    (a keyframe removed as redundant): the job then waits for the job of that frame, as the one-thread order would
    have placed it first (jobs run in submission order, so a job only waits for running ones)."""

    def __init__(self, filler: TrajectoryFiller, threads: int):
        self.f, self.threads, self.count = filler, threads, 0
        self.ops: queue.Queue = queue.Queue()
        for _ in range(threads):
            self.ops.put(filler.op.spawn())
        self.job_of: dict[int, Future] = {}  # frame -> the future of the job that re-places it
        self.own = threading.local()  # own.frames: the frames of the job this thread runs
        self.pending: list[Future] = []
        self.cur: Optional[tuple[int, Tensor, Tensor, list[_Item]]] = None  # the run being gathered
        self.ex = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="dgslam-refill")

    @property
    def anchor(self) -> Optional[int]:
        return None if self.cur is None else self.cur[0]

    def __enter__(self) -> "_Parallel":
        return self

    def keyframe(self, idx: int, frame: Frame) -> None:
        self._submit()
        image, depth = self.f.grid.tensors(frame)
        self.cur = (idx, image, depth, [])

    def frame(self, item: _Item) -> None:
        self.cur[3].append(item)

    def _submit(self) -> None:
        c = self.cur
        if c is None or not c[3]:
            return
        while len(self.pending) >= 2 * self.threads:
            self.count += self.pending.pop(0).result()
        fut = self.ex.submit(self._job, *c)
        for it in c[3]:
            self.job_of[it[0]] = fut
        self.pending.append(fut)

    def __exit__(self, exc_type, *exc) -> None:
        try:
            if exc_type is None:
                self._submit()
                for fut in self.pending:
                    self.count += fut.result()
        finally:
            self.ex.shutdown(wait=True)

    def _job(self, anchor: int, a_img: Tensor, a_depth: Tensor, items: list[_Item]) -> int:
        f = self.f
        set_torch_threads(1)
        self.own.frames = {it[0] for it in items}
        op = self.ops.get()
        try:
            if anchor in f.window.in_op:  # the entry the online front end made (as the one-thread filler uses)
                op.adopt_frame(anchor, f.op)
            else:
                op.add_frame(anchor, a_img, a_depth)
            n = f._place_all(op, anchor, items, self._start_pose)
            op.remove_frame(anchor)
        finally:
            self.ops.put(op)
        return n

    def _start_pose(self, idx: int) -> Tensor:
        kposes, anchors = self.f._kposes, self.f.anchors
        while True:
            f, waited = idx, False
            while f not in kposes:
                nxt = anchors[f].keyframe
                fut = self.job_of.get(nxt)
                if fut is not None and not fut.done() and nxt not in self.own.frames:
                    fut.result()
                    waited = True
                    break
                f = nxt
            if not waited:
                return resolve_pose(idx, kposes, anchors)
