"""``MotionMaskGenerator``: the motion mask of a keyframe, as the SLAM loop asks for it (paper section 3.2).

Example::

    gen = MotionMaskGenerator(cfg.masks, intrinsics, device)
    res = gen.keyframe_mask(depth_i, pose_i, [(depth_j, pose_j), ...], semantic_i)
    res.fused                  # [H, W] bool, True = dynamic: drop from tracking, mapping, adding
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch

from dgslam.geometry.camera import Intrinsics
from dgslam.masks.config import MasksConfig
from dgslam.masks.depth_warp import depth_warp_mask
from dgslam.masks.fusion import fuse_masks
from dgslam.masks.propagate import as_ages, propagate_labels
from dgslam.masks.segments import depth_segments, fill_labelled

Tensor = torch.Tensor


@dataclass
class MaskResult:
    """Masks of one keyframe, each ``[H, W]`` bool with True = dynamic.

    Attributes:
        warp: depth-warp mask combined over the window, united with the labels carried from the
            window keyframes when ``masks.propagate``, then grown over the depth segments it mostly
            covers when ``masks.segment_fill`` (all False without a window or with ``use_depth_warp: false``).
        semantic: the semantic prior as used (all False when absent or ``use_semantic: false``).
        fused: ``warp | semantic``, dilated by ``masks.dilation`` (paper eq. (7)).
        votes: ``[H, W]`` int, how many window keyframes could judge each pixel.
        age: ``[H, W]`` int64 label age (undilated): 0 where there is direct evidence (depth warp or
            semantic prior), a > 0 where the label was carried a keyframes past its last direct
            evidence, -1 = static. Later keyframes inherit from it: pass it as the window entry's third item.
    """

    warp: Tensor
    semantic: Tensor
    fused: Tensor
    votes: Tensor
    age: Tensor


def _as_tensor(x, device, dtype=None) -> Tensor:
    if isinstance(x, np.ndarray):
        x = torch.from_numpy(np.ascontiguousarray(x))
    return torch.as_tensor(x, device=device, dtype=dtype)


class MotionMaskGenerator:
    """Depth-warp masks over a keyframe window fused with a semantic prior.

    Args:
        cfg: the ``masks`` config section.
        intrinsics: the camera of the depth maps passed in.
        device: where the work is done.
    """

    def __init__(self, cfg: MasksConfig, intrinsics: Intrinsics, device: torch.device | str = "cpu"):
        if cfg.window < 1:
            raise ValueError(f"masks.window = {cfg.window}: must be >= 1")
        if cfg.search_radius < 0 or cfg.dilation < 0:
            raise ValueError("masks.search_radius and masks.dilation must be >= 0 pixels")
        self.cfg = cfg
        self.intr = intrinsics
        self.device = torch.device(device)
        # depth segments of recent keyframes by the caller's key (a keyframe's depth never changes, and its mask is
        # re-judged several times while it is in the window): key -> (labels, count); the newest SEGMENT_CACHE kept
        self._segments: dict = {}

    SEGMENT_CACHE = 16

    def _depth_segments(self, depth: np.ndarray, key) -> tuple[np.ndarray, int]:
        if key is not None and key in self._segments:
            return self._segments[key]
        out = depth_segments(depth, self.cfg.segment_jump, self.intr, self.cfg.segment_concave, self.cfg.segment_baseline)
        if key is not None:
            self._segments[key] = out
            while len(self._segments) > self.SEGMENT_CACHE:
                self._segments.pop(next(iter(self._segments)))
        return out

    @property
    def threshold(self) -> float:
        """e_th in the unit of ``masks.residual`` (metres, or a fraction of the depth)."""
        return self.cfg.e_th if self.cfg.residual == "absolute" else self.cfg.e_th_relative

    def warp_mask(self, depth_i, pose_i, window: Sequence[tuple], key=None) -> tuple[Tensor, Tensor, Tensor]:
        """Depth-warp mask of keyframe i over the last ``masks.window`` entries of ``window``.

        ``window`` entries are ``(depth_j, pose_j)`` or ``(depth_j, pose_j, age_j)``; with
        ``masks.propagate`` and every entry carrying ``age_j`` (that keyframe's
        :attr:`MaskResult.age`, or a bool mask read as age 0), labels are carried forward
        (:mod:`dgslam.masks.propagate`).

        ``key``: a name of ``depth_i`` (e.g. its frame index) under which its depth segments are kept for later calls
        with the same key and depth (None = not kept).

        Returns (dynamic ``[H, W]`` bool, ages ``[H, W]`` int64: 0 = direct depth-warp evidence,
        a > 0 = carried, -1 = static; votes ``[H, W]`` int).
        """
        d_i = _as_tensor(depth_i, self.device, torch.float32)
        H, W = d_i.shape
        if (H, W) != (self.intr.height, self.intr.width):
            raise ValueError(f"depth_i is {W}x{H} but the intrinsics are {self.intr.width}x{self.intr.height}")
        window = list(window)[-self.cfg.window:]
        if not self.cfg.use_depth_warp or not window:
            z = torch.zeros((H, W), dtype=torch.long, device=self.device)
            empty = torch.zeros((H, W), dtype=torch.bool, device=self.device)
            return empty, torch.full((H, W), -1, dtype=torch.long, device=self.device), z
        for k, entry in enumerate(window):
            if len(entry) not in (2, 3):
                raise ValueError(f"window entry {k}: expected (depth, pose) or (depth, pose, age), got {len(entry)} items")
            if tuple(entry[0].shape) != (H, W):
                raise ValueError(f"window entry {k}: depth is {list(entry[0].shape)}, keyframe i is [{H}, {W}]")
            if len(entry) == 3 and entry[2] is not None and tuple(entry[2].shape) != (H, W):
                raise ValueError(f"window entry {k}: mask is {list(entry[2].shape)}, keyframe i is [{H}, {W}]")
        depths_j = torch.stack([_as_tensor(e[0], self.device, torch.float32) for e in window])
        poses_j = torch.stack([_as_tensor(e[1], self.device, torch.float64) for e in window])
        pose_i = _as_tensor(pose_i, self.device, torch.float64)
        res = depth_warp_mask(
            d_i, pose_i, depths_j, poses_j, self.intr,
            e_th=self.threshold, residual=self.cfg.residual, foreground_only=self.cfg.foreground_only,
            combine=self.cfg.combine, sampling=self.cfg.sampling, search_radius=self.cfg.search_radius,
        )
        fresh = res.dynamic
        ages = torch.full((H, W), -1, dtype=torch.long, device=self.device)
        if self.cfg.propagate and all(len(e) == 3 and e[2] is not None for e in window):
            ages_j = torch.stack([as_ages(_as_tensor(e[2], self.device)) for e in window])
            ages = propagate_labels(d_i, pose_i, depths_j, poses_j, ages_j, self.intr,
                                    self.cfg.propagate_tolerance, self.cfg.propagate_max_age)
        carried = ages >= 0
        dyn = fresh | carried
        if self.cfg.segment_fill:
            voted = (res.votes > 0).cpu().numpy()
            labels, n = self._depth_segments(d_i.cpu().numpy(), key)

            def fill(m: Tensor) -> Tensor:
                out = fill_labelled(m.cpu().numpy(), voted, labels, n, self.cfg.segment_fraction)
                return torch.from_numpy(out).to(self.device)

            fresh = fill(fresh)
            # pixels only the carried labels' fill reaches get the oldest age: they are not carried on
            dyn = fill(dyn) if carried.any() else fresh
        ages = torch.where(dyn & ~carried, torch.full_like(ages, self.cfg.propagate_max_age), ages)
        ages = torch.where(fresh, torch.zeros_like(ages), ages)
        return dyn | fresh, ages, res.votes

    def keyframe_mask(self, depth_i, pose_i, window: Sequence[tuple], semantic_i=None, key=None) -> MaskResult:
        """Motion mask of keyframe i (paper eq. (7)).

        Args:
            depth_i: ``[H, W]`` metres, 0 = invalid (tensor or numpy).
            pose_i: ``[4, 4]`` camera-to-world pose of keyframe i.
            window: ``[(depth_j [H, W], pose_j [4, 4]), ...]`` or ``[(depth_j, pose_j, age_j [H, W]), ...]``
                earlier keyframes, oldest first; the last ``masks.window`` are used (see :meth:`warp_mask`).
            semantic_i: optional ``[H, W]`` bool semantic prior (True = dynamic).
            key: see :meth:`warp_mask` (the same key must always come with the same depth).
        Returns:
            :class:`MaskResult`.
        """
        warp, ages, votes = self.warp_mask(depth_i, pose_i, window, key=key)
        H, W = warp.shape
        if semantic_i is not None and self.cfg.use_semantic:
            sem = _as_tensor(semantic_i, self.device).to(torch.bool)
            if tuple(sem.shape) != (H, W):
                raise ValueError(f"semantic_i is {list(sem.shape)}, depth_i is [{H}, {W}]")
        else:
            sem = torch.zeros((H, W), dtype=torch.bool, device=self.device)
        fused = fuse_masks(warp, sem, self.cfg.dilation)
        ages = torch.where(sem, torch.zeros_like(ages), ages)
        return MaskResult(warp=warp, semantic=sem, fused=fused, votes=votes, age=ages)
