"""Tracking loss in the loop (``recovery``): the consistency check of a tracked pose, the record of frames without a
pose, and the search for a relocalisation against the mapped keyframes (dgslam/tracking/recovery.py does the
geometry: :func:`depth_consistency`, :class:`Relocaliser`).

A pose that fails its check, or an unusable frame, gives the frame no pose (:meth:`LossLog.lose`); after a failed
check tracking is lost and the next usable frames go to :meth:`RecoveryController.search` (no tracking, no mapping)
until one matches a mapped keyframe.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Optional

import torch

from dgslam.geometry.camera import Intrinsics
from dgslam.mapping.keyframe import downscale_images
from dgslam.mapping.mapper import Mapper
from dgslam.slam.frame_input import FrameInput
from dgslam.slam.keyframes import KeyframeRegistry
from dgslam.tracking.recovery import (Consistency, RecoveryConfig, Relocaliser, depth_consistency, frame_usable,
                                      thumbnail)

Tensor = torch.Tensor
log = logging.getLogger("dgslam.slam")


class LossLog:
    """Frames with no pose, the loss intervals ``[first, last]`` (frame indices and time stamps), relocalisations and
    failed checks; ``lost``: tracking is lost (the next frames go to the relocaliser)."""

    def __init__(self):
        self.lost = False
        self.frames_lost: list[int] = []
        self.losses: list[list[int]] = []
        self.loss_times: list[list[float]] = []
        self.relocalisations = 0
        self.pose_check_failures = 0
        self.in_loss = False  # the last frame got no pose

    def lose(self, inp: FrameInput, why: str, relocalise: bool = True) -> None:
        """``inp`` gets no pose and is counted in ``frames_lost`` (a run of such frames is one entry of ``losses``).
        ``relocalise``: its pose failed a check, so tracking is lost. An unusable frame (``relocalise=False``) only
        has no pose: the next usable frame is tracked as usual, and checked."""
        f = inp.frame
        self.frames_lost.append(int(f.index))
        first = not self.in_loss
        if first:
            self.losses.append([int(f.index), int(f.index)])
            self.loss_times.append([float(f.timestamp), float(f.timestamp)])
        self.losses[-1][1] = int(f.index)
        self.loss_times[-1][1] = float(f.timestamp)
        self.in_loss = True
        if relocalise and not self.lost:
            self.lost = True
            log.warning("tracking lost at frame %d (%s, t=%.3f): %s; no poses and no mapping until relocalised",
                        f.index, f.name, f.timestamp, why)
        elif first:
            log.warning("frame %d (%s, t=%.3f) has no pose: %s", f.index, f.name, f.timestamp, why)
        else:
            log.debug("frame %d has no pose: %s", f.index, why)

    def tracked(self) -> None:
        """The last frame got a pose (a later lost frame starts a new loss interval)."""
        self.in_loss = False

    def check_failed(self) -> None:
        """A tracked pose failed its check (it is relocalised or lost next)."""
        self.pose_check_failures += 1

    def relocalised(self) -> None:
        """Tracking was found again."""
        self.lost = False
        self.relocalisations += 1

    def summary(self, frames_skipped: int) -> dict:
        """``metrics.json``'s tracking-loss counts so far."""
        return {"frames_lost": len(self.frames_lost), "relocalisations": self.relocalisations,
                "losses": [list(x) for x in self.losses], "lost_now": self.lost,
                "pose_check_failures": self.pose_check_failures, "frames_skipped": frames_skipped}

    def state_dict(self) -> dict:
        return {k: getattr(self, k) for k in ("lost", "frames_lost", "losses", "loss_times", "relocalisations",
                                              "pose_check_failures", "in_loss")}

    def load_state_dict(self, state: dict) -> None:
        for k, v in state.items():
            setattr(self, k, v)


@dataclass(frozen=True)
class Match:
    """A relocalisation: the frame's camera-to-world ``pose [4, 4]`` from mapped keyframe ``keyframe``."""

    pose: Tensor
    keyframe: int
    inliers: int
    check: Consistency


class RecoveryController:
    """The checks and the relocalisation search (module docstring); ``seconds``: time spent here."""

    def __init__(self, cfg: RecoveryConfig, intr: Intrinsics, map_downscale: int):
        self.cfg = cfg
        self.intr = intr
        self.map_downscale = map_downscale
        self.relocaliser = Relocaliser(cfg)
        self.thumbs: dict[int, Tensor] = {}  # mapped keyframe -> thumbnail (relocalisation ranking)
        self.seconds = 0.0

    @property
    def enabled(self) -> bool:
        return self.cfg.enabled

    def usable(self, inp: FrameInput) -> tuple[bool, str]:
        return frame_usable(inp.rgb, inp.depth, self.cfg)

    def check(self, inp: FrameInput, pose: Tensor, keyframes: KeyframeRegistry) -> Optional[Consistency]:
        """The consistency of camera-to-world ``pose`` with the last registered keyframe (None: none to check
        against)."""
        last = keyframes.last()
        if last is None or last.depth is None:
            return None
        t0 = time.perf_counter()
        chk = depth_consistency(inp.depth, inp.static_prior, pose, last.depth, ~last.dynamic,
                                keyframes.pose(last.index), self.intr, self.intr, self.cfg, grey=inp.grey,
                                ref_grey=last.grey)
        self.seconds += time.perf_counter() - t0
        log.debug("frame %d check against keyframe %d: %s", inp.index, last.index, chk)
        return chk

    def passes(self, chk: Optional[Consistency]) -> bool:
        """A tracked pose passes (or there was nothing to check it against)."""
        return chk is None or chk.passes(self.cfg, small_overlap=True)

    def search(self, inp: FrameInput, mapper: Mapper, last_registered: Optional[int]) -> Optional[Match]:
        """Match ``inp`` against the mapped keyframes (``mapper`` after its tasks: a map view's); the confirmed match
        with the most consistent pixels, or None."""
        rc = self.cfg
        t0 = time.perf_counter()
        try:
            if not mapper.order:
                return None
            for k in mapper.order:
                if k not in self.thumbs:
                    self.thumbs[k] = thumbnail(mapper.keyframes[k].rgb, rc.thumbnail)
            r, d, s = downscale_images(inp.rgb, inp.depth, inp.static_or_all, self.map_downscale)
            best = None
            last_good = last_registered if (last_registered is not None and last_registered in mapper.keyframes) else None
            for k in self.relocaliser.rank(r, {q: self.thumbs[q] for q in mapper.order}, always=last_good):
                kf = mapper.keyframes[k]
                m = self.relocaliser.match(r, d, s, kf.rgb, kf.depth, kf.static, kf.pose_c2w, mapper.intr,
                                           seed=inp.index)
                if m is None:
                    continue
                pose, inliers = m
                chk = depth_consistency(d, s, pose, kf.depth, kf.static, kf.pose_c2w, mapper.intr, mapper.intr, rc,
                                        grey=r.mean(0), ref_grey=kf.rgb.mean(0))
                log.debug("frame %d against keyframe %d: %d inliers, %s", inp.index, k, inliers, chk)
                if chk.passes(rc, rc.confirm_consistent) and (best is None or chk.consistent > best.check.consistent):
                    best = Match(pose, k, inliers, chk)
            return best
        finally:
            self.seconds += time.perf_counter() - t0

    def state_dict(self) -> dict:
        return {"thumbs": dict(self.thumbs), "seconds": self.seconds}

    def load_state_dict(self, state: dict) -> None:
        self.thumbs = dict(state["thumbs"])
        self.seconds = float(state["seconds"])
