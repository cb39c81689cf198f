"""Umeyama / Horn alignment recovers known transforms; ATE invariances; RPE time-delta pairs vs a brute-force oracle."""
import numpy as np
import pytest
import torch

from dgslam.eval import Trajectory, ate, horn, rpe, umeyama
from dgslam.eval.align import apply_alignment
from dgslam.eval.rpe import pair_indices, rotation_angle_deg
from dgslam.geometry import se3


def _rot(rng):
    return se3.so3_exp(torch.as_tensor(rng.normal(0, 1.5, 3))).numpy()


def test_umeyama_recovers_se3_and_sim3():
    rng = np.random.default_rng(0)
    for _ in range(10):
        src = rng.normal(0, 2, (50, 3))
        R, t, s = _rot(rng), rng.normal(0, 5, 3), rng.uniform(0.2, 3.0)
        dst = s * src @ R.T + t
        R1, t1, s1 = umeyama(src, dst, with_scale=True)
        np.testing.assert_allclose(R1, R, atol=1e-10)
        np.testing.assert_allclose(t1, t, atol=1e-9)
        assert s1 == pytest.approx(s, rel=1e-10)
        R2, t2, s2 = umeyama(src, src @ R.T + t)
        np.testing.assert_allclose(R2, R, atol=1e-10)
        np.testing.assert_allclose(t2, t, atol=1e-9)
        assert s2 == 1.0


def test_umeyama_matches_horn_and_is_least_squares_under_noise():
    rng = np.random.default_rng(1)
    src = rng.normal(0, 1, (40, 3))
    R, t = _rot(rng), rng.normal(0, 1, 3)
    dst = src @ R.T + t + rng.normal(0, 0.05, src.shape)
    Ru, tu, _ = umeyama(src, dst)
    Rh, th = horn(src, dst)
    np.testing.assert_allclose(Ru, Rh, atol=1e-9)
    np.testing.assert_allclose(tu, th, atol=1e-9)
    assert np.linalg.det(Ru) == pytest.approx(1.0)
    cost = lambda R_, t_: np.sum((src @ R_.T + t_ - dst) ** 2)  # noqa: E731
    best = cost(Ru, tu)
    for _ in range(50):  # no small rotation/translation perturbation does better
        dR = se3.so3_exp(torch.as_tensor(rng.normal(0, 0.01, 3))).numpy()
        assert cost(dR @ Ru, tu + rng.normal(0, 0.01, 3)) >= best


def test_umeyama_planar_points_give_a_rotation_not_a_reflection():
    rng = np.random.default_rng(2)
    src = np.c_[rng.normal(0, 1, (30, 2)), np.zeros(30)]
    R = _rot(rng)
    R1, _, _ = umeyama(src, src @ R.T)
    assert np.linalg.det(R1) == pytest.approx(1.0)
    np.testing.assert_allclose(src @ R1.T, src @ R.T, atol=1e-9)
    with pytest.raises(ValueError, match="at least 3"):
        umeyama(src[:2], src[:2])


def _traj(rng, n=120):
    t = 100.0 + np.arange(n) / 30.0
    xi = np.cumsum(rng.normal(0, 0.03, (n, 6)), 0)
    return Trajectory(t, se3.se3_exp(torch.as_tensor(xi)).numpy())


def test_ate_zero_for_transformed_copy_and_invariant_to_gt_world_frame():
    rng = np.random.default_rng(3)
    gt = _traj(rng)
    T = se3.se3_exp(torch.tensor([1.0, 2.0, -0.5, 0.3, 2.0, -1.0], dtype=torch.float64)).numpy()
    est = Trajectory(gt.timestamps, T[None] @ gt.poses)
    assert ate(gt, est).stats["rmse"] < 1e-9
    assert ate(gt, est, align="none").stats["rmse"] > 0.1
    scaled = Trajectory(gt.timestamps, apply_alignment(est.poses, np.eye(3), np.zeros(3), 0.5))
    assert ate(gt, scaled, align="sim3").stats["rmse"] < 1e-9
    # a left (world) transform of the ground truth, e.g. BONN's evaluation transform, leaves aligned ATE unchanged
    noisy = Trajectory(gt.timestamps, se3.se3_exp(torch.as_tensor(rng.normal(0, 0.02, (len(gt), 6)))).numpy() @ gt.poses)
    a = ate(gt, noisy).stats["rmse"]
    b = ate(Trajectory(gt.timestamps, T[None] @ gt.poses), noisy).stats["rmse"]
    assert a == pytest.approx(b, abs=1e-12)


def test_ate_counts_and_skips_nonfinite_rows():
    rng = np.random.default_rng(4)
    gt = _traj(rng)
    P = gt.poses.copy()
    P[[3, 50]] = np.nan
    r = ate(Trajectory(gt.timestamps, P), gt)
    assert r.stats["n"] == len(gt) - 2 and r.counts["n_gt_nonfinite"] == 2
    assert "2 gt rows non-finite" in r.table()
    with pytest.raises(ValueError, match="no estimated pose within"):
        ate(gt, Trajectory(gt.timestamps + 50.0, gt.poses))


def test_rpe_zero_for_rigidly_moved_copy_and_known_drift():
    rng = np.random.default_rng(5)
    gt = _traj(rng)
    T = se3.se3_exp(torch.tensor([1.0, 2.0, -0.5, 0.3, 2.0, -1.0], dtype=torch.float64)).numpy()
    r = rpe(gt, Trajectory(gt.timestamps, T[None] @ gt.poses), delta=3)
    assert r.trans_stats["max"] < 1e-9 and r.rot_stats["max"] < 1e-6
    # an extra motion D in every step (P_i+1 = P_i inv(Q_i) Q_i+1 D): every delta-1 relative error is exactly D
    D = se3.se3_exp(torch.tensor([0.01, 0.0, 0.0, 0.0, 0.0, np.radians(0.5)], dtype=torch.float64)).numpy()
    P = [gt.poses[0]]
    for i in range(len(gt) - 1):
        P.append(P[-1] @ np.linalg.inv(gt.poses[i]) @ gt.poses[i + 1] @ D)
    P = np.stack(P)
    r = rpe(gt, Trajectory(gt.timestamps, P), delta=1)
    np.testing.assert_allclose(r.trans_errors, np.linalg.norm(D[:3, 3]), atol=1e-9)
    np.testing.assert_allclose(r.rot_errors, 0.5, atol=1e-7)


def test_rpe_time_delta_pairs_match_oracle():
    rng = np.random.default_rng(6)
    t = np.sort(100.0 + np.cumsum(rng.uniform(0.02, 0.05, 200)))
    for delta in (0.1, 0.5, 1.0):
        pairs = pair_indices(t, delta, "seconds", all_pairs=True, tol=0.02)
        oracle = []
        for i in range(len(t)):
            j = min(range(i + 1, len(t)), key=lambda k: abs(t[k] - t[i] - delta), default=None)
            if j is not None and abs(t[j] - t[i] - delta) <= 0.02:
                oracle.append((i, j))
        assert [tuple(p) for p in pairs.tolist()] == oracle
    chain = pair_indices(t, 0.5, "seconds", all_pairs=False, tol=0.02)
    assert all(a[1] == b[0] for a, b in zip(chain[:-1], chain[1:]))


def test_rotation_angle_precise_near_zero_and_pi():
    for ang in (1e-7, 0.3, np.pi - 1e-6):
        R = se3.so3_exp(torch.tensor([0.0, ang, 0.0], dtype=torch.float64)).numpy()
        assert rotation_angle_deg(R) == pytest.approx(np.degrees(ang), rel=1e-6)
