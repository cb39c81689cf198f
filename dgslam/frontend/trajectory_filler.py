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
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from dgslam.geometry import se3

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
