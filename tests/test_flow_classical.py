"""ClassicalUpdate: DIS flow at the 1/8 grid against known correspondences of a textured plane."""
import math

import cv2
import numpy as np
import pytest
import torch

from dgslam.frontend.config import FrontendConfig
from dgslam.frontend.operators import UpdateOperator, make_update_operator
from dgslam.frontend.operators.classical import ClassicalUpdate
from dgslam.frontend.operators.classical_ops import block_affine_intercept, blocks, gauss_weight, rigid_depth_fit


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def assert_near(a, b, atol=1e-5, rtol=1e-5):
    """allclose with the worst difference in the message (torch.testing's import is slow)."""
    assert a.shape == b.shape, (a.shape, b.shape)
    diff = (a - b).abs()
    assert torch.all(diff <= atol + rtol * b.abs()), f"max |a - b| = {float(diff.max()):.3g}"

H, W = 192, 256
FX = FY = 200.0
CX, CY = (W - 1) / 2, (H - 1) / 2
K = np.array([[FX, 0, CX], [0, FY, CY], [0, 0, 1.0]])


def texture(seed: int, h: int, w: int) -> np.ndarray:
    """Multi-scale smooth noise in [0, 1], float32 [h, w]."""
    rng = np.random.default_rng(seed)
    img = np.zeros((h, w), np.float32)
    for s, amp in [(1.5, 0.4), (4.0, 0.35), (12.0, 0.25)]:
        n = cv2.GaussianBlur(rng.random((h, w)).astype(np.float32), (0, 0), s)
        n = (n - n.mean()) / (n.std() + 1e-9)
        img += amp * n
    return ((img - img.min()) / (img.max() - img.min())).astype(np.float32)


def rot(axis, angle):
    return cv2.Rodrigues(np.asarray(axis, np.float64) * angle)[0]


def plane_scene(R, t, seed=0, occluder=False):
    """Frame a sees the plane n.X = d (a camera, n = (0, 0.2, -1) normalised, d = 2 m); b = R X + t.

    Returns image a, image b (RGB tensors), depth a, depth b, homography Hab (a pixels -> b pixels)
    and a boolean [H, W] mask of b pixels covered by an occluder present only in b.
    """
    n = np.array([0.0, 0.2, 1.0])
    n /= np.linalg.norm(n)
    d = 2.0
    Hab = K @ (R + np.outer(t, n) / d) @ np.linalg.inv(K)  # X_a on plane: n.X_a = d
    tex = texture(seed, H, W)
    img_a = tex
    img_b = cv2.warpPerspective(tex, Hab, (W, H), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    occ = np.zeros((H, W), bool)
    if occluder:
        patch = texture(seed + 99, 60, 60)
        img_b = img_b.copy()
        img_b[60:120, 100:160] = patch
        occ[60:120, 100:160] = True
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = np.stack([(u - CX) / FX, (v - CY) / FY, np.ones_like(u)], -1)
    za = d / (rays @ n)
    # depth of b: the plane in b's frame, n_b = R n, d_b = d + n_b . t
    nb = R @ n
    db = d + nb @ t
    zb = db / (rays @ nb)
    if occluder:
        zb = zb.copy()
        zb[occ] = 1.0  # the occluder is nearer than the plane
    to_t = lambda g: torch.from_numpy(np.repeat(g[None], 3, 0).astype(np.float32))
    return to_t(img_a), to_t(img_b.astype(np.float32)), torch.from_numpy(za.astype(np.float32)), torch.from_numpy(zb.astype(np.float32)), Hab, occ


def true_cells(Hab):
    """True 1/8-grid coords [h, w, 2] of the cell centres of a in b."""
    h, w = H // 8, W // 8
    ky, kx = np.mgrid[0:h, 0:w].astype(np.float64)
    p = np.stack([8 * kx + 3.5, 8 * ky + 3.5, np.ones_like(kx)], -1) @ Hab.T
    q = p[..., :2] / p[..., 2:]
    return torch.from_numpy(((q - 3.5) / 8.0).astype(np.float32))


def grid():
    h, w = H // 8, W // 8
    ys, xs = torch.meshgrid(torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32), indexing="ij")
    return torch.stack([xs, ys], -1)


def run(op, scene, coords=None):
    a, b, za, zb, Hab, occ = scene
    op.add_frame(0, a, za)
    op.add_frame(1, b, zb)
    if coords is None:
        coords = grid()
    valid = torch.ones(coords.shape[:2], dtype=torch.bool)
    ii, jj = torch.tensor([0, 1]), torch.tensor([1, 0])
    back = grid() + (grid() - coords)  # a rough induced backward flow
    return op.update(ii, jj, torch.stack([coords, back]), torch.stack([valid, valid]))


MOTION = (rot([0.2, 1.0, 0.1], math.radians(3.0)), np.array([0.08, -0.03, 0.05]))


def test_targets_match_true_correspondences_subpixel():
    scene = plane_scene(*MOTION)
    op = ClassicalUpdate(FrontendConfig(), torch.device("cpu"))
    assert isinstance(op, UpdateOperator)
    rev = run(op, scene)
    truth = true_cells(scene[4])
    err = (rev.target[0] - truth).norm(dim=-1)
    good = rev.weight[0].min(-1).values > 0.5
    assert good.float().mean() > 0.6, "most cells of a fully visible textured plane should be trusted"
    # 1/8-grid pixels: far below one cell (0.1 cell = 0.8 full-res px)
    assert err[good].median() < 0.03 and err[good].max() < 0.15, (err[good].median(), err[good].max())
    assert rev.target.shape == (2, H // 8, W // 8, 2) and rev.weight.shape == (2, H // 8, W // 8, 2)
    assert rev.damping is None
    assert (rev.weight >= 0).all() and (rev.weight <= 1).all()
    # cells whose true target leaves frame b get no weight
    out = (truth[..., 0] < -1) | (truth[..., 0] > W // 8) | (truth[..., 1] < -1) | (truth[..., 1] > H // 8)
    assert out.any()
    assert rev.weight[0][out].max() < 0.05


def test_large_motion_needs_the_induced_initialisation():
    R, t = rot([0.0, 1.0, 0.0], math.radians(9.0)), np.array([0.05, 0.0, 0.0])  # ~35 px flow at this focal length
    scene = plane_scene(R, t, seed=3)
    truth = true_cells(scene[4])
    op = ClassicalUpdate(FrontendConfig(), torch.device("cpu"))
    # induced coords off by a smooth pose-like error (~1 cell) plus per-cell depth noise (0.3 cell)
    rng = torch.Generator().manual_seed(0)
    ky = torch.arange(truth.shape[0], dtype=torch.float32)[:, None]
    smooth = torch.stack([0.8 + 0.02 * ky.expand(truth.shape[:2]), -0.5 + 0.0 * ky.expand(truth.shape[:2])], -1)
    init = truth + smooth + 0.3 * torch.randn(truth.shape, generator=rng)
    rev = run(op, scene, init)
    good = rev.weight[0].min(-1).values > 0.5
    err = (rev.target[0] - truth).norm(dim=-1)
    assert good.float().mean() > 0.6
    assert err[good].median() < 0.03
    # from zero DIS does not find this motion: the cells it gets wrong must not be trusted
    rev0 = run(ClassicalUpdate(FrontendConfig(), torch.device("cpu")), scene)
    good0 = rev0.weight[0].min(-1).values > 0.5
    assert good0.float().mean() < good.float().mean()
    err0 = (rev0.target[0] - truth).norm(dim=-1)
    assert int((err0[good0] > 0.5).sum()) <= 0.01 * good0.numel()  # at most a few confident mistakes


def test_occluded_cells_get_low_weight():
    scene = plane_scene(*MOTION, occluder=True)
    op = ClassicalUpdate(FrontendConfig(), torch.device("cpu"))
    rev = run(op, scene)
    truth = true_cells(scene[4])
    occ = torch.from_numpy(scene[5])
    # cells of a whose true target lands well inside the occluder in b
    tx = (8 * truth[..., 0] + 3.5).round().long().clamp(0, W - 1)
    ty = (8 * truth[..., 1] + 3.5).round().long().clamp(0, H - 1)
    hidden = torch.zeros_like(occ)
    hidden[68:112, 108:152] = True
    inside = hidden[ty, tx]
    assert inside.sum() >= 10
    w = rev.weight[0].min(-1).values
    assert w[inside].mean() < 0.15, w[inside].mean()
    visible = ~occ[ty, tx] & (w > 0)
    assert w[visible].mean() > 3 * w[inside].mean()


def test_depth_inconsistency_lowers_weight():
    a, b, za, zb, Hab, occ = plane_scene(*MOTION)
    zb_bad = zb.clone()
    zb_bad[:, : W // 4] *= 1.3  # a quarter of b's depth is inconsistent with any rigid motion
    op = ClassicalUpdate(FrontendConfig(), torch.device("cpu"))
    rev = run(op, (a, b, za, zb_bad, Hab, occ))
    truth = true_cells(Hab)
    w = rev.weight[0].min(-1).values
    bad = (truth[..., 0] > 1) & (truth[..., 0] < (W // 4 - 16) / 8)
    goodside = (truth[..., 0] > (W // 4 + 16) / 8) & (truth[..., 0] < W // 8 - 2)
    assert w[goodside].mean() > 0.5 and w[bad].mean() < 0.1, (w[goodside].mean(), w[bad].mean())


def test_deterministic_and_cached():
    scene = plane_scene(*MOTION)
    r1 = run(ClassicalUpdate(FrontendConfig(), torch.device("cpu")), scene)
    op = ClassicalUpdate(FrontendConfig(), torch.device("cpu"))
    r2 = run(op, scene)
    assert torch.equal(r1.target, r2.target) and torch.equal(r1.weight, r2.weight)
    assert set(op._pairs) == {(0, 1), (1, 0)}
    op.remove_frame(1)
    assert not op._pairs and set(op._frames) == {0}
    with pytest.raises(KeyError, match="frame 1"):
        op.update(torch.tensor([0]), torch.tensor([1]), grid()[None], torch.ones(1, H // 8, W // 8, dtype=torch.bool))


def test_retired_pairs_keep_their_flow_unless_configured_not_to():
    """keep_retired: edges leaving the active graph keep their cached flow, so a pair proposed again is served without
    a new DIS flow (same targets); keep_retired=false forgets it, as drop_edges does."""
    scene = plane_scene(*MOTION)
    op = ClassicalUpdate(FrontendConfig(), torch.device("cpu"))
    first = run(op, scene)
    entry = op._pairs[(0, 1)]
    calls = []
    flows = op._flows
    op._flows = lambda *a, **k: calls.append(a[:2]) or flows(*a, **k)
    op.retire_edges(torch.tensor([0, 1]), torch.tensor([1, 0]))
    assert op._pairs[(0, 1)] is entry
    again = run(op, scene)
    assert calls == [] and torch.equal(again.target, first.target) and torch.equal(again.weight, first.weight)
    cfg = FrontendConfig()
    cfg.classical.keep_retired = False
    off = ClassicalUpdate(cfg, torch.device("cpu"))
    run(off, scene)
    off.retire_edges(torch.tensor([0, 1]), torch.tensor([1, 0]))
    assert not off._pairs


def test_mean_flow_matches_true_motion():
    a, b, za, zb, Hab, _ = plane_scene(*MOTION)
    op = ClassicalUpdate(FrontendConfig(), torch.device("cpu"))
    op.add_frame(0, a, za)
    op.add_frame(1, b, zb)
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    p = np.stack([u, v, np.ones_like(u)], -1) @ Hab.T
    mag = np.linalg.norm(p[..., :2] / p[..., 2:] - np.stack([u, v], -1), axis=-1)
    inside = (p[..., 0] / p[..., 2] > 0) & (p[..., 0] / p[..., 2] < W - 1) & (p[..., 1] / p[..., 2] > 0) & (p[..., 1] / p[..., 2] < H - 1)
    assert abs(op.mean_flow(0, 1) - mag[inside].mean()) < 0.15 * mag[inside].mean()
    assert op.mean_flow(0, 0) < 0.1


def test_half_resolution_flow():
    cfg = FrontendConfig()
    cfg.classical.flow_scale = 0.5
    scene = plane_scene(*MOTION)
    rev = run(ClassicalUpdate(cfg, torch.device("cpu")), scene)
    err = (rev.target[0] - true_cells(scene[4])).norm(dim=-1)
    good = rev.weight[0].min(-1).values > 0.5
    assert good.float().mean() > 0.5 and err[good].median() < 0.06


def test_block_affine_intercept_exact_for_affine_flow():
    B, h, w = 8, 3, 4
    ys, xs = torch.meshgrid(torch.arange(h * B, dtype=torch.float64), torch.arange(w * B, dtype=torch.float64), indexing="ij")
    flow = torch.stack([0.3 * xs - 0.1 * ys + 2.0, 0.05 * xs + 0.2 * ys - 1.0])
    wts = torch.rand(h * B, w * B, generator=torch.Generator().manual_seed(1), dtype=torch.float64) ** 4
    got = block_affine_intercept(flow, wts, B, ridge=0.0)
    cx = torch.arange(w, dtype=torch.float64) * B + 3.5
    cy = torch.arange(h, dtype=torch.float64) * B + 3.5
    ref = torch.stack(torch.meshgrid(cy, cx, indexing="ij")[::-1], -1)  # [h, w, 2] (x, y)
    ref = torch.stack([0.3 * ref[..., 0] - 0.1 * ref[..., 1] + 2.0, 0.05 * ref[..., 0] + 0.2 * ref[..., 1] - 1.0], -1)
    assert_near(got, ref, atol=1e-8)
    # blocks() agrees with a loop
    x = torch.arange(h * B * w * B, dtype=torch.float64).reshape(h * B, w * B)
    bl = blocks(x, B)
    assert torch.equal(bl[1, 2], x[B : 2 * B, 2 * B : 3 * B].reshape(-1))


def test_block_affine_intercept_is_the_ridge_weighted_least_squares_fit_of_each_block():
    # a non-affine field and random weights: every block against its own normal equations solved in numpy
    B, h, w, ridge = 4, 2, 3, 0.05
    g = torch.Generator().manual_seed(3)
    flow = torch.randn(2, h * B, w * B, generator=g, dtype=torch.float64)
    wts = torch.rand(h * B, w * B, generator=g, dtype=torch.float64)
    got = block_affine_intercept(flow, wts, B, ridge=ridge).numpy()
    d = np.arange(B) - (B - 1) / 2.0
    dy, dx = np.meshgrid(d, d, indexing="ij")
    A = np.stack([np.ones(B * B), dx.ravel(), dy.ravel()], -1)
    for by in range(h):
        for bx in range(w):
            sl = (slice(by * B, (by + 1) * B), slice(bx * B, (bx + 1) * B))
            wv = wts[sl].numpy().ravel()
            M = A.T @ (wv[:, None] * A) + ridge * wv.sum() * np.diag([1e-9, 1.0, 1.0])
            for c in range(2):
                sol = np.linalg.solve(M, A.T @ (wv * flow[c][sl].numpy().ravel()))
                assert abs(got[by, bx, c] - sol[0]) < 1e-9


def test_gauss_weight_is_the_gaussian_and_never_negative_or_larger_than_its_floor_far_out():
    x = torch.tensor([0.0, 0.5, -1.0, 3.0, 8.9, 9.5, 50.0, -1e4, float("inf")])
    got = gauss_weight(x, 1.0)
    ref = torch.exp(-(x.double() ** 2))
    near = x.abs() < 9.0
    assert torch.allclose(got[near].double(), ref[near], rtol=1e-4, atol=0.0)
    far = ~near
    assert bool((got[far] >= 0).all()) and bool((got[far] <= 2e-35).all())
    assert abs(float(gauss_weight(torch.tensor([2.0]), 2.0)) - math.exp(-1.0)) < 1e-6


def test_rigid_depth_fit_recovers_plane_motion():
    rng = np.random.default_rng(0)
    R, t = MOTION
    u = rng.uniform(-1, 1, 500)
    v = rng.uniform(-1, 1, 500)
    za = rng.uniform(1, 3, 500)
    X = np.stack([u * za, v * za, za], -1)  # intrinsics = identity in normalised coords
    zb = X @ R[2] + t[2]
    zb[:50] *= 1.5  # outliers
    coef = rigid_depth_fit(*(torch.from_numpy(x) for x in (u, v, za, zb)), iters=6, scale=0.05)
    np.testing.assert_allclose(coef.numpy(), np.r_[R[2], t[2]], atol=1e-3)


def test_factory_picks_classical_and_names_missing_weights(tmp_path):
    cfg = FrontendConfig()
    assert isinstance(make_update_operator(cfg, torch.device("cpu")), ClassicalUpdate)
    cfg.weights = str(tmp_path / "droid.pth")
    with pytest.raises(FileNotFoundError, match="frontend.weights") as e:
        make_update_operator(cfg, torch.device("cpu"))
    assert "droid.pth" in str(e.value)


def test_stale_pair_is_recomputed_from_better_induced_coords():
    R, t = rot([0.0, 1.0, 0.0], math.radians(9.0)), np.array([0.05, 0.0, 0.0])
    scene = plane_scene(R, t, seed=3)
    truth = true_cells(scene[4])
    op = ClassicalUpdate(FrontendConfig(), torch.device("cpu"))
    first = run(op, scene)  # started from zero motion: DIS misses most of this motion
    entry = op._pairs[(0, 1)]
    again = run(op, scene)  # same coords: served from the cache
    assert op._pairs[(0, 1)] is entry and torch.equal(again.target, first.target)
    better = run(op, scene, truth)  # induced coords moved by ~4 cells: recomputed from them
    assert op._pairs[(0, 1)] is not entry and op._pairs[(0, 1)]["reflows"] == 1
    good = better.weight[0].min(-1).values > 0.5
    assert good.float().mean() > 2 * (first.weight[0].min(-1).values > 0.5).float().mean()
    assert (better.target[0] - truth).norm(dim=-1)[good].median() < 0.03
    entry = op._pairs[(0, 1)]
    run(op, scene)  # max_reflows = 1: no further recomputation
    assert op._pairs[(0, 1)] is entry


def test_flow_eval_ground_truth_matches_the_plane_homography():
    from dgslam.eval.flow import cell_ground_truth, patch_residual
    from dgslam.geometry.camera import Intrinsics

    R, t = MOTION
    a, b, za, zb, Hab, _ = plane_scene(R, t)
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3] = torch.from_numpy(R)
    T[:3, 3] = torch.from_numpy(t)
    coords, ok = cell_ground_truth(za, Intrinsics(FX, FY, CX, CY, W, H), T)
    assert ok.float().mean() > 0.95
    truth = true_cells(Hab)
    # the block median depth is the depth at the block centre up to the plane's tilt across 8 px
    assert (coords - truth).norm(dim=-1)[ok].max() < 0.01
    ga, gb = a[0], b[0]
    inside = (truth[..., 0] > 1) & (truth[..., 0] < W // 8 - 2) & (truth[..., 1] > 1) & (truth[..., 1] < H // 8 - 2)
    assert patch_residual(ga, gb, truth)[inside].mean() < 0.3 * patch_residual(ga, gb, truth + 0.25)[inside].mean()


def test_bad_start_falls_back_to_zero_motion():
    scene = plane_scene(*MOTION)
    truth = true_cells(scene[4])
    # a pose guess with a wrong roll of 25 degrees about the image centre (tens of px off, non-uniform)
    g = grid()
    c = torch.tensor([(W // 8 - 1) / 2, (H // 8 - 1) / 2])
    ang = math.radians(25.0)
    Rz = torch.tensor([[math.cos(ang), -math.sin(ang)], [math.sin(ang), math.cos(ang)]])
    wrong = (g - c) @ Rz.T + c
    cfg = FrontendConfig()
    cfg.classical.init_smooth_cells = 0.0
    cfg.classical.retry_zero_below = 0.0
    stuck = run(ClassicalUpdate(cfg, torch.device("cpu")), scene, wrong)
    rescued = run(ClassicalUpdate(FrontendConfig(), torch.device("cpu")), scene, wrong)
    cover = lambda r: (r.weight[0].min(-1).values > 0.5).float().mean()
    assert cover(rescued) > 0.6 and cover(rescued) > 2 * cover(stuck)
    good = rescued.weight[0].min(-1).values > 0.5
    assert (rescued.target[0] - truth).norm(dim=-1)[good].median() < 0.03


def test_spread_pairs_spreads_starts_and_drops_pairs_without_ground_truth():
    from dgslam.eval.flow import spread_pairs

    valid = np.ones(20, bool)
    assert spread_pairs(20, [1, 3], 4, valid) == [(0, 1), (6, 7), (12, 13), (18, 19), (0, 3), (5, 8), (11, 14), (16, 19)]
    valid[7] = False
    assert spread_pairs(20, [1], 4, valid) == [(0, 1), (12, 13), (18, 19)]
    assert spread_pairs(3, [3], 4, valid) == []  # a gap as long as the sequence: no pairs


def test_cell_weighted_mean_against_pixel_loop():
    from dgslam.frontend.cells import cell_weighted_mean

    rng = np.random.default_rng(3)
    mag = torch.from_numpy(rng.random((12, 20)))
    wgt = torch.from_numpy(rng.random((3, 5)) * (rng.random((3, 5)) > 0.3))
    num = den = 0.0
    for y in range(12):  # each cell's weight on each of its 4 x 4 pixels
        for x in range(20):
            num += float(mag[y, x]) * float(wgt[y // 4, x // 4])
            den += float(wgt[y // 4, x // 4])
    assert abs(cell_weighted_mean(mag, wgt) - num / den) < 1e-12
    assert abs(cell_weighted_mean(mag, None) - float(mag.mean())) < 1e-12
    assert abs(cell_weighted_mean(mag, torch.zeros(3, 5)) - float(mag.mean())) < 1e-12
    with pytest.raises(ValueError, match="multiple"):
        cell_weighted_mean(mag, torch.ones(5, 5))


def test_motion_filter_ignores_a_mover_on_the_static_cells():
    """A still camera and a textured square sliding 12 px: over every pixel the mean flow is the mover's share; over
    the keyframe's static cells (the square's cells weighted 0) it is the camera's, ~0. A mask with too few static
    cells (frontend.filter_min_static) falls back to every pixel."""
    from dgslam.frontend.motion_filter import MotionFilter

    bg = texture(5, H, W)
    patch = texture(6, 64, 64)
    a, b = bg.copy(), bg.copy()
    a[64:128, 64:128] = patch
    b[64:128, 76:140] = patch
    img = lambda g: torch.from_numpy(np.repeat(g[None], 3, 0))
    z = torch.full((H, W), 2.0)
    op = ClassicalUpdate(FrontendConfig(), torch.device("cpu"))
    op.add_frame(0, img(a), z)
    op.add_frame(1, img(b), z)
    static = torch.ones(H // 8, W // 8, dtype=torch.float64)
    static[6:19, 6:20] = 0.0  # the square's cells and the ones it moves over, in frame 0's grid
    all_px = op.mean_flow(0, 1)
    still = op.mean_flow(0, 1, weight=static)
    assert all_px > 0.6, all_px  # the square is 8 % of the image, 12 px: ~1 px over every pixel
    assert still < 0.15 * all_px, (still, all_px)
    mf = MotionFilter(thresh=0.5, min_static=0.1)
    assert mf.admit(op, 0, 1) and abs(mf.last_flow - all_px) < 1e-9
    assert not mf.admit(op, 0, 1, static) and abs(mf.last_flow - still) < 1e-9
    few = torch.zeros_like(static)
    few[0, 0] = 1.0  # 1 of 768 cells static: below min_static, every pixel counts
    assert mf.admit(op, 0, 1, few) and abs(mf.last_flow - all_px) < 1e-9
