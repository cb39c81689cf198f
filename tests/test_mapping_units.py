"""Mapping unit tests: SSIM against scikit-image, adding radius (KD-tree vs brute force), pruning rules, recheck."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from dgslam.geometry.camera import Intrinsics
from dgslam.geometry.se3 import make_pose, se3_exp
from dgslam.mapping import adding, pruning
from dgslam.mapping.keyframe import downscale_images, downscale_intrinsics
from dgslam.mapping.losses import masked_l1, masked_ssim, ssim_map
from dgslam.mapping.window import select_window


# ----------------------------------------------------------------------------- SSIM / L1
def test_ssim_matches_skimage_in_the_interior():
    from skimage.metrics import structural_similarity

    rng = np.random.default_rng(0)
    x = rng.random((3, 40, 50))
    y = np.clip(x + 0.1 * rng.standard_normal(x.shape), 0, 1)
    ours = ssim_map(torch.tensor(x), torch.tensor(y)).numpy()
    for c in range(3):
        _, ref = structural_similarity(
            x[c], y[c], data_range=1.0, gaussian_weights=True, sigma=1.5, use_sample_covariance=False, full=True
        )
        # skimage truncates its Gaussian at 3.5 sigma (window 11 for sigma 1.5) and pads by reflection: compare interior
        np.testing.assert_allclose(ours[c, 6:-6, 6:-6], ref[6:-6, 6:-6], atol=1e-6)


def test_masked_ssim_ignores_masked_pixels_and_is_one_for_identical():
    rng = np.random.default_rng(1)
    x = torch.tensor(rng.random((3, 32, 32)), dtype=torch.float32)
    y = x.clone()
    mask = torch.ones(32, 32, dtype=torch.bool)
    mask[:, 16:] = False
    y_bad = y.clone()
    y_bad[:, :, 20:] = 0.0  # the target holds something else in part of the masked region
    render = y_bad.clone()
    render[:, :, 20:] = 1.0  # render differs from target only inside the masked region
    assert float(masked_ssim(render, y_bad, mask)) == pytest.approx(1.0, abs=1e-6)
    assert float(masked_ssim(x, y, None)) == pytest.approx(1.0, abs=1e-6)


def test_masked_l1_counts_only_mask_pixels():
    a = torch.zeros(3, 4, 4)
    b = torch.zeros(3, 4, 4)
    b[:, 0, 0] = 1.0
    b[:, 3, 3] = 5.0
    m = torch.zeros(4, 4, dtype=torch.bool)
    m[0, 0] = m[1, 1] = True
    assert float(masked_l1(a, b, m)) == pytest.approx(0.5)
    assert float(masked_l1(a[0], b[0], torch.zeros(4, 4, dtype=torch.bool))) == 0.0


# ----------------------------------------------------------------------------- adding
def test_insertion_radius_small_in_texture_large_in_flat():
    rgb = torch.full((3, 20, 40), 0.5)
    rgb[:, :, 20:] = torch.rand(3, 20, 20, generator=torch.Generator().manual_seed(0))
    r = adding.insertion_radius(rgb, 0.02, 0.06, 0.01, 0.1)
    assert torch.allclose(r[:, :15], torch.full_like(r[:, :15], 0.06))
    assert float(r[:, 25:].mean()) < 0.035


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_radius_checks_match_brute_force(seed):
    rng = np.random.default_rng(seed)
    existing = rng.random((300, 3))
    cands = rng.random((400, 3))
    radii = rng.uniform(0.02, 0.12, 400)
    np.testing.assert_array_equal(
        adding.far_from_existing(cands, radii, existing), adding.far_from_existing_reference(cands, radii, existing)
    )
    np.testing.assert_array_equal(adding.thin_candidates(cands, radii), adding.thin_candidates_reference(cands, radii))


def test_accepted_candidates_respect_the_radius():
    rng = np.random.default_rng(3)
    existing = rng.random((200, 3))
    cands = rng.random((1000, 3))
    radii = rng.uniform(0.03, 0.1, 1000)
    keep = adding.far_from_existing(cands, radii, existing)
    idx = np.nonzero(keep)[0]
    keep2 = adding.thin_candidates(cands[idx], radii[idx])
    acc = idx[keep2]
    assert len(acc) > 10
    d_exist = np.sqrt(((cands[acc, None] - existing[None]) ** 2).sum(-1)).min(1)
    assert (d_exist >= radii[acc]).all()
    for a in range(len(acc)):
        for b in range(a + 1, len(acc)):
            i, j = acc[a], acc[b]
            assert np.linalg.norm(cands[i] - cands[j]) >= radii[i]
    # every rejected candidate has a reason: an existing point or an accepted earlier candidate within the radius
    for i in np.setdiff1d(np.arange(1000), acc):
        near_exist = np.sqrt(((existing - cands[i]) ** 2).sum(-1)).min() < radii[i]
        earlier = acc[acc < i]
        near_acc = len(earlier) and (np.sqrt(((cands[earlier] - cands[i]) ** 2).sum(-1)) < radii[earlier]).any()
        assert near_exist or near_acc


def test_candidate_pixels_stages():
    H, W = 8, 12
    depth = torch.full((H, W), 2.0)
    depth[0, 0] = 0.0  # invalid
    static = torch.ones(H, W, dtype=torch.bool)
    static[:, 11] = False
    alpha = torch.ones(H, W)
    alpha[:, :4] = 0.0  # never seen -> stage 1 on the stride-2 grid
    alpha[5, 6] = 0.3  # under-fitting by opacity
    rdepth = depth.clone()
    rdepth[2, 8] = 2.5  # under-fitting by depth
    c = adding.candidate_pixels(alpha, rdepth, depth, static, 0.01, 2, 0.5, 0.1, 1)
    got = {(int(p) // W, int(p) % W): int(s) for p, s in zip(c.pixels, c.stage)}
    want = {(v, u): 1 for v in range(0, H, 2) for u in range(0, 4, 2) if (v, u) != (0, 0)}
    want[(5, 6)] = 2
    want[(2, 8)] = 2
    assert got == want


def test_knn_scales_on_a_grid():
    g = np.stack(np.meshgrid(np.arange(5), np.arange(5), [0.0], indexing="ij"), -1).reshape(-1, 3) * 0.05
    s = adding.knn_scales(g[12:13], np.delete(g, 12, 0), 3, 0.001, 1.0)  # centre point: 4 neighbours at 5 cm
    assert s[0] == pytest.approx(0.05)


# ----------------------------------------------------------------------------- pruning
def test_prune_faded_removes_exactly_the_old_transparent_seen_ones():
    rng = np.random.default_rng(5)
    n = 400
    op = torch.tensor(rng.uniform(0.0, 0.2, n))
    birth = torch.tensor(rng.integers(0, 10, n))
    seen = torch.tensor(rng.random(n) < 0.6)
    got = pruning.prune_faded(op, birth, seen, 9, 0.05, 3)
    want = [bool(seen[i]) and float(op[i]) < 0.05 and int(birth[i]) <= 6 for i in range(n)]
    assert got.tolist() == want and 0 < sum(want) < n
    assert not pruning.prune_faded(op, birth, seen, 9, 0.0, 3).any()  # 0 = off


def test_prune_by_rules_removes_exactly_the_rule_breakers():
    rng = np.random.default_rng(4)
    n = 500
    op = torch.tensor(rng.uniform(0.0, 0.02, n))
    sc = torch.tensor(rng.uniform(0.001, 0.6, (n, 3)))
    seen = torch.tensor(rng.random(n) < 0.7)
    got = pruning.prune_by_rules(op, sc, seen, 0.005, 0.4, 36.0)
    for i in range(n):
        s = sc[i].numpy()
        breaks = op[i] < 0.005 or s.max() > 0.4 or s.max() / s.min() > 36.0
        assert bool(got[i]) == (breaks and bool(seen[i])), i
    assert got.any() and (~got & seen).any()


def _plane_keyframes(intr, n=3):
    """Keyframes looking at the plane z = 2 from x = 0, 0.05, 0.10 m; depth = distance to the plane."""
    depths, statics, poses = [], [], []
    for k in range(n):
        pose = make_pose(torch.eye(3, dtype=torch.float64), torch.tensor([0.05 * k, 0.0, 0.0], dtype=torch.float64))
        depths.append(torch.full((intr.height, intr.width), 2.0, dtype=torch.float64))
        statics.append(torch.ones(intr.height, intr.width, dtype=torch.bool))
        poses.append(pose)
    return depths, statics, poses


def test_recheck_removes_unobserved_points_and_keeps_consistent_ones():
    intr = Intrinsics(50.0, 50.0, 31.5, 23.5, 64, 48)
    depths, statics, poses = _plane_keyframes(intr)
    statics[1][:, :10] = False  # a masked strip in one keyframe: no vote there
    on_plane = torch.tensor([[0.0, 0.0, 2.0], [0.3, -0.2, 2.0], [-0.4, 0.3, 2.01]], dtype=torch.float64)
    floaters = torch.tensor([[0.0, 0.0, 1.5], [0.2, 0.1, 2.5]], dtype=torch.float64)  # not on any observed surface
    outside = torch.tensor([[10.0, 0.0, 2.0]], dtype=torch.float64)  # projects outside every keyframe
    old = torch.tensor([[0.1, 0.1, 1.0]], dtype=torch.float64)  # a floater, but not a recheck candidate
    means = torch.cat([on_plane, floaters, outside, old])
    cand = torch.tensor([True] * 6 + [False])
    counts, _ = pruning.observation_counts(means, depths, statics, poses, intr, 0.05)
    assert counts.tolist()[:3] == [3, 3, 3] and counts.tolist()[3:6] == [0, 0, 0]
    rm = pruning.recheck_observations(means, cand, depths, statics, poses, intr, 0.05, 2)
    assert rm.tolist() == [False, False, False, True, True, True, False]


def test_recheck_masked_views_do_not_vote():
    intr = Intrinsics(50.0, 50.0, 31.5, 23.5, 64, 48)
    depths, statics, poses = _plane_keyframes(intr)
    for s in statics[1:]:
        s[:] = False
    means = torch.tensor([[0.0, 0.0, 2.0]], dtype=torch.float64)
    assert pruning.observation_counts(means, depths, statics, poses, intr, 0.05)[0].tolist() == [1]


# ----------------------------------------------------------------------------- window / downscale
def test_window_picks_current_last_and_most_overlapping():
    intr = Intrinsics(50.0, 50.0, 31.5, 23.5, 64, 48)
    depth = torch.full((48, 64), 2.0, dtype=torch.float64)
    poses = {}
    # keyframes 0..4 sweep away along x, 5 comes back close to 0 and 1, current 6 sits at x = 0
    xs = {0: 0.0, 1: 0.3, 2: 1.0, 3: 2.0, 4: 3.0, 5: 2.5, 6: 0.05}
    for k, x in xs.items():
        poses[k] = make_pose(torch.eye(3, dtype=torch.float64), torch.tensor([x, 0.0, 0.0], dtype=torch.float64))
    w = select_window(6, [0, 1, 2, 3, 4, 5], depth, poses, intr, 2, 400)
    assert w == [6, 5, 0, 1]
    assert select_window(0, [], depth, poses, intr, 2, 400) == [0]


def test_downscale_keeps_pixel_centre_convention():
    intr = Intrinsics(100.0, 100.0, 39.5, 29.5, 80, 60)
    small = downscale_intrinsics(intr, 2)
    assert (small.width, small.height) == (40, 30)
    assert small.cx == pytest.approx(19.5) and small.fx == pytest.approx(50.0)
    depth = torch.full((60, 80), 2.0)
    depth[0, 0] = 0.0
    depth[0, 1] = 5.0
    rgb = torch.rand(3, 60, 80)
    static = torch.ones(60, 80, dtype=torch.bool)
    static[2, 2] = False
    r, d, s = downscale_images(rgb, depth, static, 2)
    assert d[0, 0] == 2.0  # median of valid readings {5, 2, 2} is a real reading, not a mix
    assert not bool(s[1, 1]) and bool(s[0, 0])
    assert torch.allclose(r[:, 3, 4], rgb[:, 6:8, 8:10].mean((1, 2)))


def test_observation_counts_against_a_per_point_loop():
    """observation_counts and both recheck rules against a brute-force loop over points and keyframes (random
    depths with holes, random masks, depth-dependent tolerance)."""
    from dgslam.geometry.camera import project
    from dgslam.geometry.se3 import inverse, transform_points

    g = torch.Generator().manual_seed(5)
    intr = Intrinsics(40.0, 41.0, 15.5, 11.5, 32, 24)
    depths, statics, poses = _plane_keyframes(intr, n=4)
    for k in range(4):
        depths[k] = 1.0 + 3.0 * torch.rand(24, 32, generator=g, dtype=torch.float64)
        depths[k][torch.rand(24, 32, generator=g) < 0.2] = 0.0
        statics[k] = torch.rand(24, 32, generator=g) > 0.3
    means = torch.rand(400, 3, generator=g, dtype=torch.float64) * torch.tensor([3.0, 2.0, 3.5]) - torch.tensor(
        [1.5, 1.0, -0.5], dtype=torch.float64)
    tol, quad = 0.3, 0.05
    cons, chk = pruning.observation_counts(means, depths, statics, poses, intr, tol, quad)
    want_c, want_n = [], []
    for p in means:
        c = n = 0
        for d, s, pose in zip(depths, statics, poses):
            pc = transform_points(inverse(pose), p[None])
            uv, z = project(pc, intr)
            u, v, z = int(torch.round(uv[0, 0])), int(torch.round(uv[0, 1])), float(z[0])
            if not (z > 0 and 0 <= u < 32 and 0 <= v < 24) or not bool(s[v, u]) or float(d[v, u]) <= 0:
                continue
            dd = float(d[v, u])
            t = tol + quad * dd * dd
            if dd < z - t:  # occluded: the sensor sees something in front of the point
                continue
            n += 1
            c += abs(z - dd) < t
        want_c.append(c)
        want_n.append(n)
    assert cons.tolist() == want_c and chk.tolist() == want_n
    assert 0 < sum(want_c) < sum(want_n)  # the case mixes consistent, contradicted and unchecked views
    cand = torch.rand(400, generator=g) < 0.7
    for neutral in (False, True):
        rm = pruning.recheck_observations(means, cand, depths, statics, poses, intr, tol, 2, quad, neutral)
        for i in range(400):
            need = min(2, max(1, want_n[i])) if neutral else 2
            assert bool(rm[i]) == (bool(cand[i]) and want_c[i] < need), (neutral, i)


def test_recheck_unchecked_neutral_keeps_a_point_masked_elsewhere_and_drops_one_seen_through():
    """A background point behind a mover in two of three keyframes (masked there) has one consistent view: the
    default rule removes it, the neutral rule keeps it. A point floating in front of the plane is seen through and
    removed by both; the tolerance grows with depth^2."""
    intr = Intrinsics(50.0, 50.0, 31.5, 23.5, 64, 48)
    depths, statics, poses = _plane_keyframes(intr)
    for s in statics[1:]:
        s[:, :] = False  # the mover covers the view in keyframes 1 and 2
    behind_mover = torch.tensor([[0.0, 0.0, 2.0]], dtype=torch.float64)
    floater = torch.tensor([[0.0, 0.05, 1.5]], dtype=torch.float64)
    means = torch.cat([behind_mover, floater])
    cand = torch.tensor([True, True])
    old = pruning.recheck_observations(means, cand, depths, statics, poses, intr, 0.05, 2)
    new = pruning.recheck_observations(means, cand, depths, statics, poses, intr, 0.05, 2, 0.0, True)
    assert old.tolist() == [True, True] and new.tolist() == [False, True]
    off = torch.tensor([[0.0, 0.0, 2.1]], dtype=torch.float64)  # 10 cm off a 2 m plane: within 0.05 + 0.02 * 4 m
    assert pruning.observation_counts(off, depths, statics, poses, intr, 0.05)[0].tolist() == [0]
    assert pruning.observation_counts(off, depths, statics, poses, intr, 0.05, 0.02)[0].tolist() == [1]
