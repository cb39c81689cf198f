"""Pixel trust weights of mapping: a patch made inconsistent on purpose in one keyframe loses its weight, a region
the map fits badly in every view keeps it, and blurred keyframes weigh less than sharp ones."""
from __future__ import annotations

import torch
import torch.nn.functional as F

from dgslam.geometry.camera import Intrinsics, backproject
from dgslam.geometry.se3 import transform_points
from dgslam.mapping.trust import blur_weights, consistency_weights, smooth_weights

INTR = Intrinsics(50.0, 50.0, 31.5, 23.5, 64, 48)


def _window():
    """Three keyframes looking at a wall at z = 2 m from x = 0, 0.1, 0.2 m; every residual 0.02 except a world
    stripe (world x in [0.3, 0.5]) that is 0.4 in every view (the map is under-fit there)."""
    depths, poses, res = [], [], []
    for k in range(3):
        T = torch.eye(4, dtype=torch.float64)
        T[0, 3] = 0.1 * k
        d = torch.full((48, 64), 2.0, dtype=torch.float64)
        xw = transform_points(T, backproject(d, INTR).reshape(-1, 3))[:, 0].reshape(48, 64)
        r = torch.full((48, 64), 0.02, dtype=torch.float64)
        r[(xw > 0.3) & (xw < 0.5)] = 0.4
        depths.append(d)
        poses.append(T)
        res.append(r)
    return depths, poses, res


def test_patch_inconsistent_in_one_keyframe_loses_its_weight():
    depths, poses, res = _window()
    res[1][10:20, 10:22] = 0.5  # only keyframe 1 sees something there (a mover, a highlight)
    w = consistency_weights(res, depths, poses, INTR, sigma=0.1, depth_tolerance=0.05)
    assert float(w[1][10:20, 10:22].max()) < 0.1
    # the same surface in the other keyframes, and the rest of keyframe 1, keep their weight
    others = torch.ones(48, 64, dtype=torch.bool)
    others[10:20, 10:22] = False
    assert float(w[1][others].min()) > 0.9
    assert float(w[0].min()) > 0.9 and float(w[2].min()) > 0.9


def test_region_fitted_badly_in_every_view_keeps_its_weight():
    depths, poses, res = _window()
    w = consistency_weights(res, depths, poses, INTR, sigma=0.1, depth_tolerance=0.05)
    for k in range(3):
        assert float(w[k].min()) > 0.9, k  # the under-fit stripe is consistent across views: trusted


def test_pixels_seen_by_no_other_keyframe_and_depth_disagreement_are_trusted():
    depths, poses, res = _window()
    res[0][:, :2] = 0.6  # the left border of keyframe 0: no other keyframe sees it (they look further right)
    depths[2][:] = 3.0  # keyframe 2's depth disagrees with the re-projected points: not the same surface
    w = consistency_weights(res, depths, poses, INTR, sigma=0.1, depth_tolerance=0.05)
    assert float(w[0][:, :2].min()) > 0.99


def test_blur_weights_fall_on_the_blurred_keyframe():
    g = torch.Generator().manual_seed(0)
    sharp = [torch.rand(3, 48, 64, generator=g) for _ in range(3)]
    kernel = torch.ones(3, 1, 5, 5) / 25
    blurred = F.conv2d(sharp[0][None], kernel, padding=2, groups=3)[0]
    w = blur_weights([blurred, sharp[1], sharp[2]], power=1.0)
    assert w[0] < 0.3 and w[1] == 1.0 and w[2] == 1.0
    assert blur_weights([blurred, sharp[1]], power=0.0) == [1.0, 1.0]


def test_smooth_weights_is_a_min_filter():
    w = torch.ones(9, 9)
    w[4, 4] = 0.1
    s = smooth_weights(w, 1)
    assert abs(float(s[3:6, 3:6].max()) - 0.1) < 1e-6 and float(s[0, 0]) == 1.0
