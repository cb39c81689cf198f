"""Dense bundle adjustment: Schur solve = dense solve, convergence on known geometry, zero weights inert."""
import torch

from dgslam.frontend.ba import BAParams, ba_step, dense_ba
from dgslam.frontend.ba_reference import ba_step_dense
from dgslam.geometry import se3
from dgslam.geometry.camera import Intrinsics
from dgslam.geometry.projective import reproject

INTR = Intrinsics(fx=20.0, fy=20.0, cx=5.5, cy=3.5, width=12, height=8)
H, W = 8, 12


def _scene(n=4, seed=0):
    gen = torch.Generator().manual_seed(seed)
    xi = torch.zeros(n, 6, dtype=torch.float64)
    xi[1:] = torch.randn(n - 1, 6, generator=gen, dtype=torch.float64) * torch.tensor([0.05, 0.05, 0.05, 0.02, 0.02, 0.02])
    G = se3.se3_exp(xi)  # world-to-camera, G[0] = identity
    depth = 1.5 + 0.5 * torch.rand(n, H, W, generator=gen, dtype=torch.float64)
    disps = 1 / depth
    ii, jj = [], []
    for i in range(n):
        for j in range(n):
            if i != j:
                ii.append(i)
                jj.append(j)
    ii, jj = torch.tensor(ii), torch.tensor(jj)
    target = reproject(G, disps, INTR, ii, jj).coords
    return G, disps, ii, jj, target, gen


def _perturb(G, disps, gen, fixed):
    xi = torch.randn(G.shape[0], 6, generator=gen, dtype=torch.float64) * 0.01
    xi[fixed] = 0
    return se3.se3_exp(xi) @ G, disps * (1 + 0.05 * torch.randn(disps.shape, generator=gen, dtype=torch.float64))


def test_schur_step_equals_dense_solve():
    G, disps, ii, jj, target, gen = _scene(3, seed=1)
    fixed = torch.tensor([True, False, False])
    G0, d0 = _perturb(G, disps, gen, fixed)
    weight = torch.rand(target.shape, generator=gen, dtype=torch.float64)
    prior = torch.where(torch.rand(disps.shape, generator=gen) > 0.3, disps, torch.zeros_like(disps))
    eta = torch.rand(disps.shape, generator=gen, dtype=torch.float64) * 0.1
    params = BAParams(lm=1e-3, ep=0.05, disp_damping=1e-3, prior_weight=2.0)
    a = ba_step(G0, d0, INTR, ii, jj, target, weight, fixed, params, prior, eta)
    b = ba_step_dense(G0, d0, INTR, ii, jj, target, weight, fixed, params, prior, eta)
    torch.testing.assert_close(a[0], b[0], rtol=1e-6, atol=1e-9)
    torch.testing.assert_close(a[1], b[1], rtol=1e-6, atol=1e-9)
    assert a[0][0].abs().max() == 0  # the fixed pose does not move


def test_ba_converges_to_known_poses_and_depths():
    G, disps, ii, jj, target, gen = _scene(4, seed=2)
    fixed = torch.tensor([True, False, False, False])
    G0, d0 = _perturb(G, disps, gen, fixed)
    weight = torch.ones_like(target)
    # monocular BA has a scale gauge: the RGB-D prior on a few cells fixes it
    prior = torch.zeros_like(disps)
    prior[:, ::3, ::3] = disps[:, ::3, ::3]
    params = BAParams(lm=1e-4, ep=1e-6, disp_damping=1e-8, prior_weight=1.0)
    err0 = (se3.se3_log(G0 @ se3.inverse(G))).norm(dim=-1).max()
    G1, d1 = dense_ba(G0, d0, INTR, ii, jj, target, weight, fixed, params, iters=10, disp_prior=prior)
    err = (se3.se3_log(G1 @ se3.inverse(G))).norm(dim=-1).max()
    assert err0 > 1e-3
    assert err < 1e-7
    torch.testing.assert_close(d1, disps, rtol=1e-6, atol=1e-8)


def test_zero_weight_and_masked_residuals_change_nothing():
    G, disps, ii, jj, target, gen = _scene(3, seed=3)
    fixed = torch.tensor([True, False, False])
    G0, d0 = _perturb(G, disps, gen, fixed)
    weight = torch.rand(target.shape, generator=gen, dtype=torch.float64)
    zero = torch.rand(target.shape[:-1], generator=gen) < 0.3
    weight[zero] = 0
    corrupted = target.clone()
    corrupted[zero] += 50 * torch.randn(corrupted[zero].shape, generator=gen, dtype=torch.float64)
    params = BAParams(prior_weight=0.5)
    a = dense_ba(G0, d0, INTR, ii, jj, target, weight, fixed, params, iters=3, disp_prior=disps)
    b = dense_ba(G0, d0, INTR, ii, jj, corrupted, weight, fixed, params, iters=3, disp_prior=disps)
    torch.testing.assert_close(a[0], b[0], rtol=0, atol=1e-12)
    torch.testing.assert_close(a[1], b[1], rtol=0, atol=1e-12)
    # a motion mask multiplied into the weights (the frontend's masked_weight) acts the same way
    from dgslam.frontend.cells import masked_weight

    mask = (torch.rand(3, H, W, generator=gen) > 0.4).to(torch.float64)
    wm = masked_weight(torch.rand(target.shape, generator=gen, dtype=torch.float64), mask, ii)
    dyn = mask[ii] == 0
    corrupted = target.clone()
    corrupted[dyn] += 30.0
    a = dense_ba(G0, d0, INTR, ii, jj, target, wm, fixed, params, iters=3, disp_prior=disps)
    b = dense_ba(G0, d0, INTR, ii, jj, corrupted, wm, fixed, params, iters=3, disp_prior=disps)
    torch.testing.assert_close(a[0], b[0], rtol=0, atol=1e-12)


def test_motion_only_moves_only_free_poses():
    G, disps, ii, jj, target, gen = _scene(2, seed=4)
    fixed = torch.tensor([True, False])
    G0 = G.clone()
    G0[1] = se3.se3_exp(torch.tensor([0.02, -0.01, 0.01, 0.01, 0.0, -0.01], dtype=torch.float64)) @ G[1]
    G1, d1 = dense_ba(G0, disps, INTR, ii[:1], jj[:1], target[:1], torch.ones_like(target[:1]), fixed,
                      BAParams(ep=1e-8), iters=6, motion_only=True)
    assert torch.equal(d1, disps)
    torch.testing.assert_close(G1, G, rtol=0, atol=1e-9)


def _spd(gen, n, scale):
    A = torch.randn(n, 6, 6, generator=gen, dtype=torch.float64)
    return scale * (A @ A.transpose(1, 2) + 6 * torch.eye(6, dtype=torch.float64))


def test_pose_prior_schur_step_equals_dense_solve():
    G, disps, ii, jj, target, gen = _scene(3, seed=4)
    fixed = torch.tensor([True, False, False])
    G0, d0 = _perturb(G, disps, gen, fixed)
    weight = torch.rand(target.shape, generator=gen, dtype=torch.float64)
    prior_cw = se3.se3_exp(0.01 * torch.randn(3, 6, generator=gen, dtype=torch.float64)) @ G
    info = _spd(gen, 3, 50.0)
    info[1] = 0  # no prior on pose 1
    params = BAParams(lm=1e-3, ep=0.05, disp_damping=1e-3, prior_weight=2.0)
    a = ba_step(G0, d0, INTR, ii, jj, target, weight, fixed, params, disps, pose_prior=(prior_cw, info))
    b = ba_step_dense(G0, d0, INTR, ii, jj, target, weight, fixed, params, disps, pose_prior=(prior_cw, info))
    torch.testing.assert_close(a[0], b[0], rtol=1e-6, atol=1e-9)
    torch.testing.assert_close(a[1], b[1], rtol=1e-6, atol=1e-9)
    c = ba_step(G0, d0, INTR, ii, jj, target, weight, fixed, params, disps)
    assert (a[0] - c[0]).abs().max() > 1e-6  # the prior changes the step


def test_pose_prior_consistent_graph_does_not_move_and_strong_prior_holds():
    G, disps, ii, jj, target, gen = _scene(4, seed=5)
    fixed = torch.tensor([True, False, False, False])
    weight = torch.ones_like(target)
    params = BAParams(lm=1e-4, ep=1e-6, disp_damping=1e-8, prior_weight=1.0)
    info = torch.eye(6, dtype=torch.float64).repeat(4, 1, 1) * 10.0
    G1, d1 = dense_ba(G, disps, INTR, ii, jj, target, weight, fixed, params, iters=3, disp_prior=disps,
                      pose_prior=(G.clone(), info))
    torch.testing.assert_close(G1, G, atol=1e-10, rtol=0)  # flow, depth and priors all agree: nothing moves
    # pose 2's prior 2 cm off its flow-consistent pose: with a weak prior the flow wins, with a strong one the prior
    off = se3.se3_exp(torch.tensor([0.02, 0.0, 0.0, 0.0, 0.0, 0.0], dtype=torch.float64)) @ G[2]
    prior_cw = G.clone()
    prior_cw[2] = off
    errs = {}
    for strength in (1e-2, 1e9):
        L = torch.zeros(4, 6, 6, dtype=torch.float64)
        L[2] = strength * torch.eye(6, dtype=torch.float64)
        G2, _ = dense_ba(G, disps, INTR, ii, jj, target, weight, fixed, params, iters=5, disp_prior=disps,
                         pose_prior=(prior_cw, L))
        errs[strength] = float(se3.se3_log(G2[2] @ se3.inverse(off)).norm())
    assert errs[1e9] < 1e-4 < 0.015 < errs[1e-2]
