"""Depth-warp masks, window logic, fusion and the 1/8-resolution weights (dgslam.masks), on hand-made depth maps."""
import dataclasses
import math

import numpy as np

import pytest
import torch

from dgslam.geometry import se3
from dgslam.geometry.camera import Intrinsics
from dgslam.masks.config import MasksConfig
from dgslam.masks.depth_warp import (
    combine_window,
    depth_residuals,
    depth_warp_mask,
    depth_warp_mask_reference,
    relative_pose,
)
from dgslam.masks.fusion import dilate, dilate_reference, fuse_masks
from dgslam.masks.generator import MotionMaskGenerator

INTR = Intrinsics(fx=50.0, fy=50.0, cx=31.5, cy=23.5, width=64, height=48)
DT = torch.float64


def pose(tx=0.0, ty=0.0, tz=0.0, rx=0.0, ry=0.0, rz=0.0) -> torch.Tensor:
    """Camera-to-world pose from a translation (metres) and a rotation vector (radians)."""
    return se3.make_pose(se3.so3_exp(torch.tensor([rx, ry, rz], dtype=DT)), torch.tensor([tx, ty, tz], dtype=DT))


def render(T_wc: torch.Tensor, rects, intr=INTR) -> torch.Tensor:
    """Ray-cast depth ``[H, W]`` (camera z, metres) of world rectangles ``(z, x0, x1, y0, y1)`` on planes z_w = z.

    An independent oracle: plain ray/plane intersection, nearest hit wins, 0 where nothing is hit.
    """
    H, W = intr.height, intr.width
    v, u = torch.meshgrid(torch.arange(H, dtype=DT), torch.arange(W, dtype=DT), indexing="ij")
    d_c = torch.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, torch.ones_like(u)], -1)  # z = 1
    R, o = T_wc[:3, :3], T_wc[:3, 3]
    d_w = d_c @ R.T
    best = torch.full((H, W), math.inf, dtype=DT)
    for z, x0, x1, y0, y1 in rects:
        t = (z - o[2]) / d_w[..., 2]
        p = o + t[..., None] * d_w
        hit = (t > 0) & (p[..., 0] >= x0) & (p[..., 0] <= x1) & (p[..., 1] >= y0) & (p[..., 1] <= y1)
        best = torch.where(hit & (t < best), t, best)  # t is the camera-z depth because d_c has z = 1
    return torch.where(torch.isfinite(best), best, torch.zeros_like(best))


WALL = (3.0, -10.0, 10.0, -10.0, 10.0)  # a fronto-parallel wall 3 m in front of the world origin


def warp(depth_i, pose_i, window, **kw):
    return depth_warp_mask(depth_i, pose_i, torch.stack([d for d, _ in window]), torch.stack([p for _, p in window]), INTR, **kw)


def test_relative_pose_convention():
    Ti, Tj = pose(0.3, -0.1, 0.2, 0.1, 0.2, -0.1), pose(-0.2, 0.1, 0.0, -0.05, 0.1, 0.3)
    T_ji = relative_pose(Ti, Tj[None])[0]
    x_i = torch.tensor([[0.1, -0.2, 2.0]], dtype=DT)
    # camera i -> world -> camera j
    expect = se3.transform_points(se3.inverse(Tj), se3.transform_points(Ti, x_i))
    assert torch.allclose(se3.transform_points(T_ji, x_i), expect, atol=1e-12)


def test_identity_pose_marks_nothing():
    D = render(pose(), [WALL, (1.5, -0.4, 0.2, -0.3, 0.3)])
    for fg in (True, False):
        res = warp(D, pose(), [(D, pose())] * 3, e_th=0.01, foreground_only=fg)
        assert not res.dynamic.any()
        assert (res.votes == 3).all()  # every valid pixel lands on itself, inside the image
        assert torch.allclose(torch.nan_to_num(res.residual), torch.zeros_like(res.residual), atol=1e-9)


def test_static_scene_under_true_motion_marks_nothing():
    # a box in front of a wall seen from two different true poses: nothing moved, nothing is marked
    scene = [WALL, (2.0, -0.3, 0.3, -0.2, 0.4)]
    Ti, Tj = pose(0.05, -0.03, 0.0, 0.0, 0.03, 0.01), pose(-0.1, 0.04, 0.1, 0.02, -0.04, 0.0)
    res = warp(render(Ti, scene), Ti, [(render(Tj, scene), Tj)], e_th=0.05, foreground_only=True, search_radius=1)
    assert res.votes.sum() > 0.8 * INTR.width * INTR.height
    assert not res.dynamic.any()
    # the same data with the pose convention inverted (T_wc taken for T_cw) is not consistent
    bad = warp(render(Ti, scene), se3.inverse(Ti), [(render(Tj, scene), se3.inverse(Tj))], e_th=0.05, foreground_only=False)
    assert bad.dynamic.any()


def test_object_moved_in_front_of_plane_is_found():
    T = pose()
    box_now = (1.5, -0.6, -0.2, -0.3, 0.3)   # where the object is in keyframe i
    box_then = (1.5, 0.3, 0.7, -0.3, 0.3)    # where it was in keyframe j
    D_i, D_j = render(T, [WALL, box_now]), render(T, [WALL, box_then])
    gt_now = render(T, [box_now]) > 0
    gt_then = render(T, [box_then]) > 0
    res = warp(D_i, T, [(D_j, T)], e_th=0.6, foreground_only=True)
    assert torch.equal(res.dynamic, gt_now)  # exactly the object's pixels in i
    # with both signs, the wall pixels of i that j's object covered are marked too
    both = warp(D_i, T, [(D_j, T)], e_th=0.6, foreground_only=False)
    assert torch.equal(both.dynamic, gt_now | gt_then)
    # below e_th nothing is marked: the object is 1.5 m in front of the wall
    assert not warp(D_i, T, [(D_j, T)], e_th=1.6, foreground_only=True).dynamic.any()


def test_object_found_with_moving_camera():
    box_now, box_then = (1.5, -0.6, -0.2, -0.3, 0.3), (1.5, 0.3, 0.7, -0.3, 0.3)
    Ti, Tj = pose(0.1, 0.0, 0.0, 0.0, 0.05, 0.0), pose(-0.1, 0.05, 0.05, 0.02, -0.03, 0.0)
    D_i, D_j = render(Ti, [WALL, box_now]), render(Tj, [WALL, box_then])
    gt = render(Ti, [box_now]) > 0
    res = warp(D_i, Ti, [(D_j, Tj)], e_th=0.6, search_radius=1)
    # box pixels whose warp lands inside j are found; nothing else is marked
    assert not (res.dynamic & ~gt).any()
    found = (res.dynamic & gt).sum() / (gt & (res.votes > 0)).sum()
    assert found > 0.95


def test_pixels_warped_out_of_view_carry_no_vote():
    # j looks far to the right: the left part of i falls outside j
    Ti, Tj = pose(), pose(tx=2.0)
    box = (1.5, -1.2, -0.6, -0.3, 0.3)  # an object on the left of i that j never sees (out of view)
    D_i = render(Ti, [WALL, box])
    D_j = render(Tj, [WALL])  # j: just the wall
    res = warp(D_i, Ti, [(D_j, Tj)], e_th=0.6)
    uv_u = (torch.arange(INTR.width, dtype=DT) - INTR.cx) / INTR.fx  # x/z in camera i
    # a wall pixel (z=3) at camera-i x = 3*uv lands at u_j = fx*(3*uv - 2)/3 + cx
    u_j = INTR.fx * (3.0 * uv_u - 2.0) / 3.0 + INTR.cx
    outside_cols = torch.floor(u_j + 0.5) < 0  # nearest rounding is half up
    wall_only = render(Ti, [box]) == 0
    assert (res.votes[:, outside_cols][wall_only[:, outside_cols]] == 0).all()
    assert (res.votes[:, ~outside_cols][wall_only[:, ~outside_cols]] == 1).all()
    box_px = render(Ti, [box]) > 0
    assert box_px.any() and (res.votes[box_px] == 0).all()  # the object is out of j's view: no vote
    assert not res.dynamic.any()  # ... so it is not marked: no evidence either way


def test_invalid_depth_carries_no_vote():
    T = pose()
    box_now, box_then = (1.5, -0.6, -0.2, -0.3, 0.3), (1.5, 0.3, 0.7, -0.3, 0.3)
    D_i, D_j = render(T, [WALL, box_now]), render(T, [WALL, box_then])
    D_j[:, :32] = 0  # j has no depth on its left half, where i's object is
    D_i[:5] = 0  # i has no depth in its top rows
    res = warp(D_i, T, [(D_j, T)], e_th=0.6)
    assert (res.votes[:, :32] == 0).all() and (res.votes[:5] == 0).all()
    assert not res.dynamic[:, :32].any()


def test_relative_residual():
    T = pose()
    near_wall = (1.0, -10.0, 10.0, -10.0, 10.0)
    obj_now, obj_then = (0.5, -0.3, -0.1, -0.2, 0.2), (0.5, 0.1, 0.3, -0.2, 0.2)
    D_i, D_j = render(T, [near_wall, obj_now]), render(T, [near_wall, obj_then])
    gt = render(T, [obj_now]) > 0
    res, voted = depth_residuals(D_i, D_j[None], relative_pose(T, T[None]), INTR, residual="relative")
    # (D_j - z) / z = (1.0 - 0.5) / 0.5 = 1 on the object, 0 on the wall
    assert torch.allclose(res[0][gt], torch.ones(int(gt.sum()), dtype=DT))
    then = render(T, [obj_then]) > 0
    wall = ~gt & ~then & voted[0]
    assert torch.allclose(res[0][wall], torch.zeros(int(wall.sum()), dtype=DT), atol=1e-9)
    assert torch.allclose(res[0][then], torch.full((int(then.sum()),), -0.5, dtype=DT))  # (0.5 - 1.0) / 1.0
    # the object is only 0.5 m in front: missed by the 0.6 m absolute threshold, found by a 10 % relative one
    assert not warp(D_i, T, [(D_j, T)], e_th=0.6, residual="absolute").dynamic.any()
    assert torch.equal(warp(D_i, T, [(D_j, T)], e_th=0.1, residual="relative").dynamic, gt)
    # far away the same 0.5 m gap is a small fraction of the depth
    far_wall, far_obj = (6.0, -10.0, 10.0, -10.0, 10.0), (5.5, -1.5, -0.5, -1.0, 1.0)
    D_i, D_j = render(T, [far_wall, far_obj]), render(T, [far_wall])
    assert not warp(D_i, T, [(D_j, T)], e_th=0.1, residual="relative").dynamic.any()
    assert warp(D_i, T, [(D_j, T)], e_th=0.05, residual="relative").dynamic.any()


def test_window_logic_on_hand_made_masks():
    # 3 window keyframes, 1 x 6 image; columns: votes/dynamic patterns
    voted = torch.tensor([[[1, 1, 1, 1, 0, 0]], [[1, 1, 1, 0, 0, 1]], [[1, 1, 1, 0, 0, 1]]], dtype=torch.bool)
    dyn = torch.tensor([[[1, 1, 0, 1, 1, 0]], [[1, 0, 0, 0, 1, 1]], [[1, 0, 0, 0, 1, 1]]], dtype=torch.bool)
    # col 0: all dynamic; col 1: one of three; col 2: none; col 3: the only voter says dynamic;
    # col 4: "dynamic" from pairs that did not vote (ignored); col 5: both voters say dynamic
    any_, votes, dv = combine_window(dyn, voted, "any")
    assert votes.tolist() == [[3, 3, 3, 1, 0, 2]] and dv.tolist() == [[3, 1, 0, 1, 0, 2]]
    assert any_.tolist() == [[True, True, False, True, False, True]]
    assert combine_window(dyn, voted, "all")[0].tolist() == [[True, False, False, True, False, True]]
    assert combine_window(dyn, voted, "majority")[0].tolist() == [[True, False, False, True, False, True]]
    with pytest.raises(ValueError, match="masks.combine"):
        combine_window(dyn, voted, "some")


def test_window_any_vs_all_on_scene():
    """An object moving right: against the nearest keyframe it overlaps itself, against the oldest it does not."""
    T = pose()
    boxes = [(1.5, x, x + 0.4, -0.3, 0.3) for x in (-0.8, -0.6, -0.4)]  # oldest ... newest (i)
    D = [render(T, [WALL, b]) for b in boxes]
    window = [(D[0], T), (D[1], T)]
    gt = render(T, [boxes[2]]) > 0
    any_ = warp(D[2], T, window, e_th=0.6, combine="any").dynamic
    all_ = warp(D[2], T, window, e_th=0.6, combine="all").dynamic
    assert torch.equal(any_, gt)  # the oldest keyframe no longer has the object anywhere on i's object
    assert (all_ <= any_).all() and all_.sum() < any_.sum()  # the nearest one overlaps: intersection loses it


def test_union_with_semantic_and_dilation():
    warp_m = torch.zeros(6, 8, dtype=torch.bool)
    warp_m[1, 1] = True
    sem = torch.zeros(6, 8, dtype=torch.bool)
    sem[4, 5:7] = True
    fused = fuse_masks(warp_m, sem, 0)
    assert fused.sum() == 3 and fused[1, 1] and fused[4, 5] and fused[4, 6]
    assert torch.equal(fuse_masks(warp_m, None, 0), warp_m)
    for r in (1, 2):
        assert torch.equal(fuse_masks(warp_m, sem, r), dilate_reference(warp_m | sem, r))
    g = torch.Generator().manual_seed(0)
    m = torch.rand(20, 30, generator=g) > 0.93
    assert torch.equal(dilate(m, 2), dilate_reference(m, 2))


def _scene_pair(seed):
    g = torch.Generator().manual_seed(seed)
    rects = [WALL] + [
        (float(1.0 + 1.5 * torch.rand(1, generator=g)), float(-1 + torch.rand(1, generator=g)), float(torch.rand(1, generator=g)),
         float(-0.8 + 0.5 * torch.rand(1, generator=g)), float(0.5 * torch.rand(1, generator=g)))
        for _ in range(3)
    ]
    Ti = pose(*(0.1 * (torch.rand(6, generator=g) - 0.5)).tolist())
    poses_j = [pose(*(0.2 * (torch.rand(6, generator=g) - 0.5)).tolist()) for _ in range(2)]
    moved = [(z, x0 + 0.3, x1 + 0.3, y0, y1) for (z, x0, x1, y0, y1) in rects[1:]]
    D_i = render(Ti, rects)
    D_i[torch.rand(D_i.shape, generator=g) < 0.05] = 0  # dropouts
    D_j = torch.stack([render(p, [WALL] + moved) for p in poses_j])
    D_j[torch.rand(D_j.shape, generator=g) < 0.05] = 0
    return D_i, Ti, D_j, torch.stack(poses_j)


@pytest.mark.parametrize("sampling,radius,combine,residual,fg", [
    ("nearest", 0, "any", "absolute", True),
    ("nearest", 1, "all", "absolute", False),
    ("bilinear", 0, "majority", "relative", True),
    ("bilinear", 1, "any", "relative", False),
])
def test_fast_matches_slow_reference(sampling, radius, combine, residual, fg):
    D_i, Ti, D_j, Tj = _scene_pair(3)
    e_th = 0.3 if residual == "absolute" else 0.1
    kw = dict(e_th=e_th, residual=residual, foreground_only=fg, combine=combine, sampling=sampling, search_radius=radius)
    fast = depth_warp_mask(D_i, Ti, D_j, Tj, INTR, **kw).dynamic
    slow = depth_warp_mask_reference(D_i, Ti, D_j, Tj, INTR, **kw)
    assert fast.any()  # the comparison is not vacuous
    assert torch.equal(fast, slow)


def test_generator_window_semantic_and_switches():
    T = pose()
    box_now, box_then = (1.5, -0.6, -0.2, -0.3, 0.3), (1.5, 0.3, 0.7, -0.3, 0.3)
    D_i, D_then, D_static = render(T, [WALL, box_now]), render(T, [WALL, box_then]), render(T, [WALL, box_now])
    gt = render(T, [box_now]) > 0
    sem = torch.zeros_like(gt)
    sem[40:44, 50:60] = True
    gen = MotionMaskGenerator(MasksConfig(window=1), INTR, "cpu")
    # only the last `window` keyframes are used: the old keyframe with the object elsewhere is ignored
    r = gen.keyframe_mask(D_i.float(), T, [(D_then.float(), T), (D_static.float(), T)], sem.numpy())
    assert not r.warp.any() and torch.equal(r.fused, sem) and torch.equal(r.semantic, sem)
    gen2 = MotionMaskGenerator(MasksConfig(window=2), INTR, "cpu")
    r = gen2.keyframe_mask(D_i.float(), T, [(D_then.float(), T), (D_static.float(), T)], sem)
    assert torch.equal(r.warp, gt) and torch.equal(r.fused, gt | sem)
    # first keyframe: no window, only the semantic prior
    r = gen2.keyframe_mask(D_i.float(), T, [], sem)
    assert not r.warp.any() and torch.equal(r.fused, sem) and (r.votes == 0).all()
    # switches
    r = MotionMaskGenerator(MasksConfig(window=2, use_semantic=False), INTR).keyframe_mask(D_i.float(), T, [(D_then.float(), T)], sem)
    assert torch.equal(r.fused, gt) and not r.semantic.any()
    r = MotionMaskGenerator(MasksConfig(window=2, use_depth_warp=False), INTR).keyframe_mask(D_i.float(), T, [(D_then.float(), T)], sem)
    assert torch.equal(r.fused, sem)
    r = MotionMaskGenerator(MasksConfig(window=2, dilation=1), INTR).keyframe_mask(D_i.float(), T, [(D_then.float(), T)], None)
    assert torch.equal(r.fused, dilate_reference(gt, 1))
    # relative residual reads e_th_relative
    gen_rel = MotionMaskGenerator(MasksConfig(residual="relative", e_th_relative=0.5), INTR)
    assert gen_rel.threshold == 0.5
    assert torch.equal(gen_rel.keyframe_mask(D_i.float(), T, [(D_then.float(), T)]).warp, gt)  # 1.5/1.5 = 1 > 0.5


def test_generator_rejects_bad_shapes():
    gen = MotionMaskGenerator(MasksConfig(), INTR)
    D = torch.ones(48, 64)
    with pytest.raises(ValueError, match="window entry 0"):
        gen.keyframe_mask(D, pose(), [(torch.ones(10, 10), pose())])
    with pytest.raises(ValueError, match="intrinsics"):
        gen.keyframe_mask(torch.ones(10, 10), pose(), [])
    with pytest.raises(ValueError, match="semantic_i"):
        gen.keyframe_mask(D, pose(), [], torch.zeros(4, 4, dtype=torch.bool))


def test_segment_fill_completes_a_free_object_and_does_not_leak():
    from dgslam.masks.segments import depth_segments, fill_segments

    D = render(pose(), [WALL, (1.5, -0.4, 0.2, -0.3, 0.3)]).numpy()
    obj = (D > 0) & (D < 2.0)
    labels, n = depth_segments(D, 0.03)
    assert n == 2 and len(np.unique(labels[obj])) == 1 and labels[obj][0] != labels[~obj][0]
    seed = obj.copy()
    seed[:, :30] = False  # the warp saw only the right part of the object
    voted = np.ones_like(obj)
    filled = fill_segments(seed, voted, D, 0.03, 0.3)
    assert np.array_equal(filled, obj)
    assert np.array_equal(fill_segments(seed, voted, D, 0.03, 0.99), seed)  # below the fraction: unchanged
    # a few false alarms on the wall do not flood the wall
    noise = np.zeros_like(obj)
    noise[2, 2] = noise[40, 60] = True
    assert np.array_equal(fill_segments(noise, voted, D, 0.03, 0.3), noise)
    # an object touching a big static surface with continuous depth merges with it: no leak
    ramp = np.tile(np.linspace(2.0, 2.5, 64), (48, 1))  # one continuous surface
    part = np.zeros_like(obj)
    part[10:20, 10:20] = True
    assert np.array_equal(fill_segments(part, voted, ramp, 0.03, 0.3), part)
    # invalid depth splits segments and is never filled
    D2 = D.copy()
    D2[:, 31] = 0
    out = fill_segments(seed & (D2 > 0), voted, D2, 0.03, 0.3)
    right = obj & (np.arange(64) > 31)[None]
    assert not out[:, 31].any() and out[right].all()
    assert np.array_equal(out[obj & ~right], (seed & (D2 > 0))[obj & ~right])  # the left part is cut off: only its seed


def test_propagation_carries_labels_over_a_self_overlapping_object():
    """A slowly moving box overlaps itself: the warp sees only its leading strip, the carried labels the rest."""
    T = pose()
    then, now = (1.5, -0.6, -0.2, -0.3, 0.3), (1.5, -0.5, -0.1, -0.3, 0.3)
    D_then, D_i = render(T, [WALL, then]).float(), render(T, [WALL, now]).float()
    gt_now, gt_then = render(T, [now]) > 0, render(T, [then]) > 0
    cfg = MasksConfig(window=1, segment_fill=False, search_radius=0, propagate_tolerance=0.03, propagate_max_age=3)
    gen = MotionMaskGenerator(cfg, INTR)
    plain = gen.keyframe_mask(D_i, T, [(D_then, T)])
    assert plain.warp.any() and (plain.warp & ~gt_now).sum() == 0 and plain.warp.sum() < 0.5 * gt_now.sum()
    # the earlier keyframe had the box marked (direct evidence, age 0): now all of it is
    r = gen.keyframe_mask(D_i, T, [(D_then, T, gt_then)])
    assert torch.equal(r.warp, gt_now)
    # ages: 0 on the leading strip (seen by the warp), 1 on the carried part, -1 elsewhere (revealed wall included)
    assert torch.equal(r.age == 0, plain.warp) and torch.equal(r.age == 1, gt_now & ~plain.warp)
    assert (r.age[~gt_now] == -1).all()
    # a label at max_age is not carried further; with propagate off, or without ages, nothing is carried
    old = torch.where(gt_then, 3, -1)
    assert torch.equal(gen.keyframe_mask(D_i, T, [(D_then, T, old)]).warp, plain.warp)
    off = MotionMaskGenerator(dataclasses.replace(cfg, propagate=False), INTR)
    assert torch.equal(off.keyframe_mask(D_i, T, [(D_then, T, gt_then)]).warp, plain.warp)
    # the semantic prior is direct evidence: age 0
    sem = torch.zeros_like(gt_now)
    sem[0:3, 0:3] = True
    assert (gen.keyframe_mask(D_i, T, [(D_then, T, gt_then)], sem).age[0:3, 0:3] == 0).all()


def test_propagation_does_not_carry_onto_revealed_background():
    """The box left: the wall now seen where it stood lies behind the box's surface in j, so it is not labelled."""
    T = pose()
    then, now = (1.5, -0.6, -0.2, -0.3, 0.3), (1.5, 0.3, 0.7, -0.3, 0.3)
    D_then, D_i = render(T, [WALL, then]).float(), render(T, [WALL, now]).float()
    gt_now, gt_then = render(T, [now]) > 0, render(T, [then]) > 0
    gen = MotionMaskGenerator(MasksConfig(window=1, segment_fill=False), INTR)
    r = gen.keyframe_mask(D_i, T, [(D_then, T, gt_then)])
    assert torch.equal(r.warp, gt_now)


@pytest.mark.parametrize("tol,max_age", [(0.03, 2), (0.2, 5)])
def test_propagation_matches_loop_reference(tol, max_age):
    from dgslam.masks.propagate import propagate_labels, propagate_labels_reference

    g = torch.Generator().manual_seed(3)
    Ti = pose(0.05, -0.02, 0.01, 0.01, -0.02, 0.005)
    Tj = torch.stack([pose(), pose(-0.04, 0.03, 0.0, 0.0, 0.03, 0.0)])
    scene = [WALL, (1.5, -0.5, -0.1, -0.3, 0.3), (2.2, 0.2, 0.6, -0.2, 0.4)]
    D_i = render(Ti, scene).float()
    D_i[5:8, 5:9] = 0  # invalid depth
    D_j = torch.stack([render(t, scene) for t in Tj]).float()
    ages = torch.randint(-1, max_age + 1, D_j.shape, generator=g)
    fast = propagate_labels(D_i, Ti, D_j, Tj, ages, INTR, tol, max_age)
    slow = propagate_labels_reference(D_i, Ti, D_j, Tj, ages, INTR, tol, max_age)
    assert torch.equal(fast, slow)
    assert (fast >= 1).any() and (fast == -1).any() and (fast <= max_age).all()


def test_mask_ages_are_integers_without_a_window():
    """The first keyframe's ages: -1 (static) except the semantic prior (0), as int64 like every other keyframe's."""
    sem = torch.zeros(48, 64, dtype=torch.bool)
    sem[:4, :4] = True
    r = MotionMaskGenerator(MasksConfig(), INTR).keyframe_mask(render(pose(), [WALL]).float(), pose(), [], sem)
    assert r.age.dtype == torch.int64 and torch.equal(r.age == 0, sem) and (r.age[~sem] == -1).all()


BIG = Intrinsics(fx=200.0, fy=200.0, cx=79.5, cy=59.5, width=160, height=120)


def _floor_depth(v: np.ndarray) -> np.ndarray:
    """Floor 0.5 m below the camera (camera y down), kept where consecutive rows differ by < 3 % (d < 2.9 m)."""
    d = np.where(v - BIG.cy > 1e-6, 0.5 * BIG.fy / np.maximum(v - BIG.cy, 1e-6), np.inf)
    return np.where(d < 2.9, d, 0.0)


def _box_on_floor():
    """Depth of the floor with a box face at z = 2 m (x in [-0.3, 0.3], y in [0.3, 0.5]) standing on it; (depth, box)."""
    v, u = np.mgrid[0:BIG.height, 0:BIG.width].astype(np.float64)
    floor = _floor_depth(v)
    x2, y2 = 2.0 * (u - BIG.cx) / BIG.fx, 2.0 * (v - BIG.cy) / BIG.fy
    box = (np.abs(x2) <= 0.3) & (y2 >= 0.3) & (y2 <= 0.5) & ((floor == 0) | (floor >= 2.0))
    return np.where(box, 2.0, floor), box


def test_concave_fold_separates_a_box_from_the_floor():
    from dgslam.masks.segments import concave_links, depth_segments

    D, box = _box_on_floor()
    floor = (D > 0) & ~box
    lab0, _ = depth_segments(D, 0.03)
    assert len(np.unique(lab0[box])) == 1 and (lab0[floor] == lab0[box][0]).mean() > 0.9  # box and floor: one segment
    lab, _ = depth_segments(D, 0.03, BIG, concave=0.3, baseline=3)
    top = lab[box][0]
    assert (lab[box] == top).mean() > 0.8  # the face stays whole but for the band within `baseline` rows of the fold
    assert (lab[floor] == top).mean() < 0.02  # and the floor is another segment
    # a plane has no fold: no link on the bare floor is cut
    v, u = np.mgrid[0:BIG.height, 0:BIG.width].astype(np.float64)
    Dp = _floor_depth(v)
    P = np.stack([(u - BIG.cx) / BIG.fx * Dp, (v - BIG.cy) / BIG.fy * Dp, Dp], -1)
    assert not concave_links(P, Dp > 0, 0, 3, 0.3).any() and not concave_links(P, Dp > 0, 1, 3, 0.3).any()
    with pytest.raises(ValueError, match="intrinsics"):
        depth_segments(D, 0.03, None, concave=0.3)
