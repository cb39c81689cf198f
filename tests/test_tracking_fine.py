"""Fine tracking against a Gaussian map: pose recovery, the reliable-pixel fallback and failure detection."""
from __future__ import annotations

import math

import pytest
import torch

from dgslam.gaussians.map import GaussianMap
from dgslam.geometry.camera import Intrinsics
from dgslam.geometry.se3 import inverse, rotation_angle, se3_exp
from dgslam.render import render_from_config
from dgslam.render.config import RenderConfig
from dgslam.tracking.config import TrackingConfig
from dgslam.tracking.fine import FineTracker
from render_scenes import textured_wall_scene as _scene

INTR = Intrinsics(60.0, 60.0, 31.5, 23.5, 64, 48)


def _observe(gmap, pose_c2w, rcfg):
    with torch.no_grad():
        out = render_from_config(gmap, INTR, inverse(pose_c2w).float(), rcfg)
    return out.color, out.depth


def _err(a, b):
    rel = inverse(a) @ b
    return float(rel[:3, 3].norm()), float(rotation_angle(rel[:3, :3]))


@pytest.fixture(scope="module")
def setup():
    rcfg = RenderConfig(sh_degree=0)
    gmap = _scene()
    gt = torch.eye(4, dtype=torch.float64)
    rgb, depth = _observe(gmap, gt, rcfg)
    return rcfg, gmap, gt, rgb, depth


def test_fine_tracking_recovers_a_perturbed_pose(setup):
    rcfg, gmap, gt, rgb, depth = setup
    start = se3_exp(torch.tensor([0.01, -0.008, 0.006, 0.004, -0.005, 0.003], dtype=torch.float64)) @ gt
    cfg = TrackingConfig(solver="adam", iters=60, lr_translation=0.002, lr_rotation=0.002, opacity_threshold=0.9)
    res = FineTracker(cfg, rcfg, INTR, torch.device("cpu")).track(gmap, rgb, depth, torch.ones_like(depth, dtype=torch.bool), start)
    t0, r0 = _err(start, gt)
    t1, r1 = _err(res.pose_c2w, gt)
    assert res.refined and not res.failure, res.reason
    assert res.loss_best < res.loss_start
    assert t1 < 0.25 * t0 and t1 < 0.004, (t0, t1)
    assert r1 < 0.5 * r0, (r0, r1)


def test_dynamic_pixels_are_ignored(setup):
    """Garbage inside the motion mask does not pull the pose: same result as on the clean image."""
    rcfg, gmap, gt, rgb, depth = setup
    start = se3_exp(torch.tensor([0.006, 0.0, 0.0, 0.0, 0.003, 0.0], dtype=torch.float64)) @ gt
    static = torch.ones_like(depth, dtype=torch.bool)
    static[10:30, 5:25] = False
    bad_rgb, bad_depth = rgb.clone(), depth.clone()
    bad_rgb[:, 10:30, 5:25] = 1.0
    bad_depth[10:30, 5:25] = 0.7
    cfg = TrackingConfig(iters=15, opacity_threshold=0.9)
    tr = FineTracker(cfg, rcfg, INTR, torch.device("cpu"))
    a = tr.track(gmap, rgb, depth, static, start)
    b = tr.track(gmap, bad_rgb, bad_depth, static, start)
    assert torch.allclose(a.pose_c2w, b.pose_c2w, atol=1e-9)


def test_too_few_reliable_pixels_keeps_the_coarse_pose(setup):
    rcfg, gmap, gt, rgb, depth = setup
    tr = FineTracker(TrackingConfig(iters=5, min_reliable_fraction=0.1), rcfg, INTR, torch.device("cpu"))
    static = torch.zeros_like(depth, dtype=torch.bool)
    static[:4, :4] = True
    res = tr.track(gmap, rgb, depth, static, gt)
    assert not res.refined and not res.failure and "reliable" in res.reason
    assert torch.equal(res.pose_c2w, gt)
    empty = tr.track(GaussianMap.empty(), rgb, depth, torch.ones_like(static), gt)
    assert not empty.refined and "empty" in empty.reason


def test_pose_jump_is_a_failure_and_keeps_the_coarse_pose(setup):
    rcfg, gmap, gt, rgb, depth = setup
    start = se3_exp(torch.tensor([0.01, 0.0, 0.0, 0.0, 0.0, 0.0], dtype=torch.float64)) @ gt
    cfg = TrackingConfig(iters=20, lr_translation=0.002, max_jump_translation=1e-4)
    res = FineTracker(cfg, rcfg, INTR, torch.device("cpu")).track(gmap, rgb, depth, torch.ones_like(depth, dtype=torch.bool), start)
    assert res.failure and not res.refined and "jump" in res.reason
    assert torch.equal(res.pose_c2w, start)
    assert res.jump_translation > 1e-4 and math.isfinite(res.loss_best)


@pytest.mark.parametrize("solver", ["adam", "gauss_newton"])
def test_cost_of_a_tracked_frame_at_other_poses_after_either_solver(setup, solver):
    """The evidence fusion re-evaluates the tracked frame's cost at other poses: after either solver, ``cost`` at the
    refined pose is the loss the solver reported there."""
    rcfg, gmap, gt, rgb, depth = setup
    start = se3_exp(torch.tensor([0.006, 0.0, 0.0, 0.0, 0.003, 0.0], dtype=torch.float64)) @ gt
    tr = FineTracker(TrackingConfig(solver=solver, iters=15, exposure=False), rcfg, INTR, torch.device("cpu"))
    res, pixels = tr.track_pixels(gmap, rgb, depth, torch.ones_like(depth, dtype=torch.bool), start)
    assert res.refined
    # (GN converges to ~1e-6 on this noise-free frame: float32 render noise, hence the absolute tolerance)
    assert math.isclose(tr.cost(gmap, pixels, res.pose_c2w, (0.0, 0.0)), res.loss_best, rel_tol=1e-3, abs_tol=1e-5)
    assert res.loss_start > 100 * 1e-5
    assert tr.cost(gmap, pixels, start, (0.0, 0.0)) > res.loss_best
    # track() is track_pixels()'s result, and a call leaves nothing behind: the same call gives the same result
    again = tr.track(gmap, rgb, depth, torch.ones_like(depth, dtype=torch.bool), start)
    assert torch.equal(again.pose_c2w, res.pose_c2w) and again.loss_best == res.loss_best
    empty, none = tr.track_pixels(GaussianMap.empty(), rgb, depth, torch.ones_like(depth, dtype=torch.bool), start)
    assert not empty.refined and none is None
