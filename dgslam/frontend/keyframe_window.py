"""The front end's keyframe store: every keyframe kept so far, oldest first, and the window the BA works on.

A keyframe holds its world-to-camera pose and its 1/8-grid inverse depths and static cell weights (the BA's
variables and inputs); the store also knows which keyframes are pinned (their poses held fixed by every BA) and which
are still registered with the update operator. A keyframe removed as redundant leaves an :class:`Anchor` to the one
before it (:mod:`dgslam.frontend.trajectory_filler`).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import torch

from dgslam.frontend.trajectory_filler import Anchor, anchor_of
from dgslam.geometry.camera import Intrinsics
from dgslam.geometry.projective import frame_distance

Tensor = torch.Tensor


@dataclass
class FrontendKeyframe:
    pose_cw: Tensor  # [4, 4] float64 world-to-camera
    disp: Tensor  # [h, w] float64 inverse depth (1/m)
    disp_sens: Tensor  # [h, w] float64 sensor inverse depth (0 = none)
    mask: Tensor  # [h, w] float64 static cell weights (1 static)
    eta: Optional[Tensor] = None  # [h, w] DROID damping from the last update
    prior_cw: Optional[Tensor] = None  # [4, 4] a pose prior from outside (the map's geometric alignment), world-to-camera
    prior_info: Optional[Tensor] = None  # [6, 6] its information on the left twist of pose_cw (BA units: grid px^2)


class KeyframeWindow:
    """Keyframes by frame index; ``order`` oldest first; the window is the newest ``size`` of them
    (``frontend.frontend_window``)."""

    def __init__(self, size: int, device: torch.device):
        self.size = size
        self.device = device
        self.kf: dict[int, FrontendKeyframe] = {}
        self.order: list[int] = []  # every keyframe in the store, oldest first
        self.pinned: set[int] = set()  # keyframes whose poses the BAs hold fixed
        self.in_op: set[int] = set()  # keyframes the update operator holds

    def __contains__(self, idx: int) -> bool:
        return idx in self.kf

    def __len__(self) -> int:
        return len(self.order)

    def __getitem__(self, idx: int) -> FrontendKeyframe:
        """Keyframe ``idx``, or KeyError naming the keyframes."""
        if idx not in self.kf:
            raise KeyError(f"frontend: frame {idx} is not a keyframe (keyframes: {self.order})")
        return self.kf[idx]

    def window(self) -> list[int]:
        """Frame indices of the newest ``size`` keyframes, oldest first."""
        return list(self.order[-self.size:])

    def add(self, idx: int, keyframe: FrontendKeyframe) -> None:
        """Store keyframe ``idx`` (already registered with the update operator) as the newest."""
        self.kf[idx] = keyframe
        self.order.append(idx)
        self.in_op.add(idx)

    def remove(self, idx: int, anchor: int) -> Anchor:
        """Drop keyframe ``idx`` (redundant); the returned anchor makes it follow keyframe ``anchor``. The caller drops
        its edges and its frame in the operator."""
        kf = self.kf.pop(idx)
        self.order.remove(idx)
        self.pinned.discard(idx)
        a = anchor_of(kf.pose_cw, self.kf[anchor].pose_cw, anchor)
        self.in_op.discard(idx)
        return a

    def poses_cw(self) -> dict[int, Tensor]:
        """Keyframe index -> [4, 4] world-to-camera pose, for every keyframe in the store."""
        return {k: v.pose_cw for k, v in self.kf.items()}

    def stack(self, frames: list[int]) -> tuple[Tensor, Tensor, Tensor, Tensor, dict[int, int]]:
        """The BA's inputs for keyframes ``frames``: poses [N, 4, 4], disps, sensor disps and masks [N, h, w], and
        the position of each frame in them."""
        pos = {f: k for k, f in enumerate(frames)}
        ks = [self.kf[f] for f in frames]
        return (
            torch.stack([k.pose_cw for k in ks]),
            torch.stack([k.disp for k in ks]),
            torch.stack([k.disp_sens for k in ks]),
            torch.stack([k.mask for k in ks]),
            pos,
        )

    def pose_prior(self, frames: list[int]) -> Optional[tuple[Tensor, Tensor]]:
        """``(prior_cw [N, 4, 4], info [N, 6, 6])`` of keyframes ``frames`` for the BA (zero information where a
        keyframe has none); None when none has one."""
        ks = [self.kf[f] for f in frames]
        if all(k.prior_info is None for k in ks):
            return None
        eye = torch.eye(4, dtype=torch.float64, device=self.device)
        zero = torch.zeros(6, 6, dtype=torch.float64, device=self.device)
        return (torch.stack([eye if k.prior_cw is None else k.prior_cw for k in ks]),
                torch.stack([zero if k.prior_info is None else k.prior_info for k in ks]))

    def distance(self, src: list[int], dst: list[int], gintr: Intrinsics, beta: float, min_depth: float) -> Tensor:
        """[len(src)] flow distance (1/8-grid px, :func:`dgslam.geometry.projective.frame_distance`) of each
        keyframe pair (src[k] -> dst[k])."""
        frames = sorted(set(src) | set(dst), key=self.order.index)
        poses, disps, _, _, pos = self.stack(frames)
        ii = torch.tensor([pos[f] for f in src], device=self.device)
        jj = torch.tensor([pos[f] for f in dst], device=self.device)
        return frame_distance(poses, disps, gintr, ii, jj, beta, min_depth)

    def state_dict(self) -> dict:
        """Plain data: ``order``, per keyframe (in that order) its ``pose_cw, disp, disp_sens, mask, eta, prior_cw,
        prior_info``, ``pinned`` and ``in_op`` (sorted lists)."""
        return {"order": list(self.order),
                "keyframes": [{"pose_cw": k.pose_cw, "disp": k.disp, "disp_sens": k.disp_sens, "mask": k.mask,
                               "eta": k.eta, "prior_cw": k.prior_cw, "prior_info": k.prior_info}
                              for k in (self.kf[f] for f in self.order)],
                "pinned": sorted(self.pinned), "in_op": sorted(self.in_op)}

    def load_state_dict(self, state: dict) -> None:
        self.order = [int(f) for f in state["order"]]
        self.kf = {f: FrontendKeyframe(**k) for f, k in zip(self.order, state["keyframes"])}
        self.pinned = {int(f) for f in state["pinned"]}
        self.in_op = {int(f) for f in state["in_op"]}
