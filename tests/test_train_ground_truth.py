"""Ground-truth flow for training (dgslam/train/ground_truth.py) against a brute-force reprojection of single pixels."""
import numpy as np
import pytest
import torch

from dgslam.geometry.camera import Intrinsics
from dgslam.geometry.se3 import se3_exp
from dgslam.train.ground_truth import grid_flow, induced_flow


def _scene(seed=0):
    rng = np.random.default_rng(seed)
    H, W = 48, 64
    intr = Intrinsics(fx=60.0, fy=58.0, cx=31.7, cy=24.2, width=W, height=H)
    depth_i = torch.from_numpy(rng.uniform(1.0, 3.0, (H, W))).float()
    depth_i[:3, :5] = 0  # no depth
    T_wi = se3_exp(torch.tensor([0.1, -0.2, 0.05, 0.02, -0.1, 0.03], dtype=torch.float64))
    T_wj = se3_exp(torch.tensor([0.25, -0.1, 0.0, 0.05, -0.02, 0.1], dtype=torch.float64))
    return intr, depth_i, T_wi, T_wj


def _brute(u, v, d, intr, T_wi, T_wj):
    K = np.array([[intr.fx, 0, intr.cx], [0, intr.fy, intr.cy], [0, 0, 1.0]])
    X = d * np.linalg.solve(K, np.array([u, v, 1.0]))
    Xw = T_wi.numpy() @ np.append(X, 1.0)
    Y = np.linalg.solve(T_wj.numpy(), Xw)[:3]
    p = K @ Y
    return p[:2] / p[2], Y[2]


def test_induced_flow_is_the_reprojection_of_each_pixel():
    intr, depth_i, T_wi, T_wj = _scene()
    coords, valid, z = induced_flow(depth_i, T_wi, T_wj, intr)
    H, W = depth_i.shape
    rng = np.random.default_rng(1)
    checked = 0
    for v, u in zip(rng.integers(0, H, 40), rng.integers(0, W, 40)):
        d = float(depth_i[v, u])
        if d == 0:
            assert not valid[v, u]
            continue
        p, zj = _brute(float(u), float(v), d, intr, T_wi, T_wj)
        assert np.allclose(coords[v, u].numpy(), p, atol=1e-3)
        assert z[v, u].item() == pytest.approx(zj, rel=1e-5)
        inside = 0 <= p[0] <= W - 1 and 0 <= p[1] <= H - 1 and zj > 0.1
        assert bool(valid[v, u]) == inside
        checked += 1
    assert checked > 30 and not valid[:3, :5].any()


def test_occlusion_and_dynamic_pixels_are_not_valid():
    intr, depth_i, T_wi, T_wj = _scene()
    coords, valid, z = induced_flow(depth_i, T_wi, T_wj, intr)
    # frame j's depth: what it would see of the same surface, except a near object over its left half
    H, W = depth_i.shape
    depth_j = torch.zeros(H, W)
    q = coords.round().long()
    ok = valid.clone()
    depth_j[q[..., 1][ok], q[..., 0][ok]] = z[ok]
    depth_j[:, : W // 2] = 0.3
    dyn = torch.zeros(H, W, dtype=torch.bool)
    dyn[20:30, 40:50] = True
    _, v2, _ = induced_flow(depth_i, T_wi, T_wj, intr, depth_j=depth_j, dynamic_i=dyn, occlusion_tol=0.05)
    lands_left = q[..., 0] < W // 2
    assert not (v2 & lands_left).any()  # hidden behind the near object in frame j
    assert not v2[dyn].any()
    assert v2.sum() > 0.2 * valid.sum()


def test_grid_flow_is_the_pixel_flow_at_cell_centres():
    intr, depth_i, T_wi, T_wj = _scene(2)
    dyn = torch.zeros_like(depth_i, dtype=torch.bool)
    dyn[8:16, 8:16] = True
    g, gv, gd = grid_flow(depth_i, T_wi, T_wj, intr, dynamic_i=dyn)
    assert g.shape == (6, 8, 2) and gd[1, 1] and gd.sum() == 1 and not gv[1, 1]
    for r, k in [(0, 3), (2, 5), (5, 7), (4, 0)]:
        d = float(depth_i[8 * r + 4, 8 * k + 4])
        p, _ = _brute(8 * k + 3.5, 8 * r + 3.5, d, intr, T_wi, T_wj)
        assert np.allclose(g[r, k].numpy(), (p - 3.5) / 8, atol=1e-4)
