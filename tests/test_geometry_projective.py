"""Projective ops of the front end: analytic Jacobians against autograd / finite differences."""
import torch

from dgslam.geometry import se3
from dgslam.geometry.camera import Intrinsics
from dgslam.geometry.projective import (
    action_jacobian,
    action_jacobian_homogeneous,
    backproject_inverse_depth,
    cell_grid,
    frame_distance,
    project_homogeneous,
    project_homogeneous_jacobian,
    reproject,
)

INTR = Intrinsics(fx=40.0, fy=42.0, cx=7.3, cy=5.1, width=16, height=12)


def _random_poses(n, gen, scale=0.1):
    xi = torch.randn(n, 6, generator=gen, dtype=torch.float64) * scale
    return se3.se3_exp(xi)


def test_action_jacobian_matches_autograd():
    gen = torch.Generator().manual_seed(0)
    p = torch.randn(5, 3, generator=gen, dtype=torch.float64)
    T = _random_poses(5, gen)
    for k in range(5):
        f = lambda xi: se3.transform_points(se3.se3_exp(xi) @ T[k], p[k : k + 1])[0]  # noqa: E731
        J = torch.autograd.functional.jacobian(f, torch.zeros(6, dtype=torch.float64))
        q = se3.transform_points(T[k], p[k : k + 1])[0]
        torch.testing.assert_close(action_jacobian(q), J)


def test_homogeneous_action_and_projection_jacobians():
    gen = torch.Generator().manual_seed(1)
    X = torch.cat([torch.randn(4, 2, generator=gen, dtype=torch.float64), torch.ones(4, 1, dtype=torch.float64) * 2,
                   torch.rand(4, 1, generator=gen, dtype=torch.float64)], -1)
    for k in range(4):
        f = lambda xi: se3.se3_exp(xi) @ X[k]  # noqa: E731
        J = torch.autograd.functional.jacobian(f, torch.zeros(6, dtype=torch.float64))
        torch.testing.assert_close(action_jacobian_homogeneous(X[k]), J)
        Jp = torch.autograd.functional.jacobian(lambda x: project_homogeneous(x, INTR), X[k])
        torch.testing.assert_close(project_homogeneous_jacobian(X[k], INTR), Jp)


def test_backprojection_roundtrip():
    g = cell_grid(12, 16, torch.float64)
    d = torch.rand(12, 16, dtype=torch.float64) + 0.2
    X = backproject_inverse_depth(g, d, INTR)
    torch.testing.assert_close(project_homogeneous(X, INTR), g)
    # [x, y, 1] / d is the metric camera point: its z is the depth 1/d
    torch.testing.assert_close(X[..., 2] / X[..., 3], 1 / d)


def test_reproject_jacobians_against_finite_differences():
    gen = torch.Generator().manual_seed(2)
    G = _random_poses(3, gen, 0.05)
    d = torch.rand(3, 12, 16, generator=gen, dtype=torch.float64) * 0.5 + 0.3
    ii = torch.tensor([0, 1, 2, 0])
    jj = torch.tensor([1, 2, 0, 2])
    rep = reproject(G, d, INTR, ii, jj, jacobians=True)
    eps = 1e-6
    for e in range(4):
        for k in range(6):
            dx = torch.zeros(3, 6, dtype=torch.float64)
            dx[ii[e], k] = eps
            cp = reproject(se3.se3_exp(dx) @ G, d, INTR, ii, jj).coords[e]
            cm = reproject(se3.se3_exp(-dx) @ G, d, INTR, ii, jj).coords[e]
            torch.testing.assert_close(rep.Ji[e, ..., k], (cp - cm) / (2 * eps), rtol=1e-5, atol=1e-5)
            dx = torch.zeros(3, 6, dtype=torch.float64)
            dx[jj[e], k] = eps
            cp = reproject(se3.se3_exp(dx) @ G, d, INTR, ii, jj).coords[e]
            cm = reproject(se3.se3_exp(-dx) @ G, d, INTR, ii, jj).coords[e]
            torch.testing.assert_close(rep.Jj[e, ..., k], (cp - cm) / (2 * eps), rtol=1e-5, atol=1e-5)
    dd = torch.zeros_like(d)
    dd[ii[0]] = eps
    cp = reproject(G, d + dd, INTR, ii, jj).coords[0]
    cm = reproject(G, d - dd, INTR, ii, jj).coords[0]
    torch.testing.assert_close(rep.Jd[0], (cp - cm) / (2 * eps), rtol=1e-5, atol=1e-5)


def test_reproject_matches_metric_pipeline():
    """Pi(G_ij Pi^-1(p, d)) equals projecting the metric point T_wc_j^-1 T_wc_i x."""
    gen = torch.Generator().manual_seed(3)
    Twc = _random_poses(2, gen, 0.1)
    d = torch.rand(2, 12, 16, generator=gen, dtype=torch.float64) + 0.3
    G = se3.inverse(Twc)
    rep = reproject(G, d, INTR, torch.tensor([0]), torch.tensor([1]))
    g = cell_grid(12, 16, torch.float64)
    x = (g[..., 0] - INTR.cx) / INTR.fx / d[0]
    y = (g[..., 1] - INTR.cy) / INTR.fy / d[0]
    pc = torch.stack([x, y, 1 / d[0]], -1).reshape(-1, 3)
    pj = se3.transform_points(G[1] @ Twc[0], pc)
    uv = torch.stack([INTR.fx * pj[:, 0] / pj[:, 2] + INTR.cx, INTR.fy * pj[:, 1] / pj[:, 2] + INTR.cy], -1)
    torch.testing.assert_close(rep.coords[0].reshape(-1, 2), uv)
    torch.testing.assert_close(rep.depth_j[0].reshape(-1), pj[:, 2])


def test_frame_distance_zero_for_identity_and_grows_with_motion():
    d = torch.ones(3, 12, 16, dtype=torch.float64)
    T = torch.eye(4, dtype=torch.float64).repeat(3, 1, 1)
    T[1, 0, 3] = 0.05
    T[2, 0, 3] = 0.2
    dist = frame_distance(T, d, INTR, torch.tensor([0, 0, 0]), torch.tensor([0, 1, 2]), beta=0.3)
    assert dist[0].abs() < 1e-12
    assert 0 < dist[1] < dist[2]
    # pure translation: the full and translation-only flows agree = fx * tx * d
    torch.testing.assert_close(dist[1], torch.tensor(INTR.fx * 0.05, dtype=torch.float64))


def test_orthonormalize_stops_constant_velocity_drift():
    """The constant-velocity model T_k T_{k-1}^-1 T_k amplifies rounding off SO(3) geometrically
    (the fr1/rpy front end blew up at frame ~50 from it); with re-projection it stays rigid."""
    from dgslam.geometry import se3

    torch.manual_seed(0)
    step = se3.se3_exp(torch.tensor([0.01, -0.02, 0.015, 0.03, -0.02, 0.05], dtype=torch.float64))
    noisy = torch.eye(4, dtype=torch.float64)
    noisy[:3, :3] += 1e-13 * torch.randn(3, 3, dtype=torch.float64)  # a rounding-sized start error

    def orth_err(T):
        R = T[:3, :3]
        return float((R @ R.T - torch.eye(3, dtype=R.dtype)).abs().max())

    def run(project):
        prev, last = noisy, step @ noisy
        for _ in range(60):
            nxt = se3.extrapolate_constant_velocity(prev, last) if project else (last @ se3.inverse(prev)) @ last
            prev, last = last, nxt
        return last

    e = orth_err(run(False))
    assert not e < 1e-6  # the drift is real (it reaches inf/NaN within the 60 steps)
    T = run(True)
    assert orth_err(T) < 1e-12 and abs(float(torch.det(T[:3, :3])) - 1) < 1e-12
    # the projection of a rotation is itself, and it keeps the translation
    R = se3.so3_exp(torch.tensor([0.3, -0.2, 1.0], dtype=torch.float64))
    P = se3.make_pose(R, torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64))
    assert torch.allclose(se3.orthonormalize(P), P, atol=1e-14)


def test_closed_form_reprojection_jacobians_equal_the_chain_rule_products():
    """reproject's written-out Jacobians against the products of the separately tested factors."""
    gen = torch.Generator().manual_seed(5)
    G = _random_poses(4, gen, 0.2)
    d = torch.rand(4, 12, 16, generator=gen, dtype=torch.float64) * 0.8 + 0.1
    ii, jj = torch.tensor([0, 1, 2, 3, 0]), torch.tensor([1, 2, 3, 0, 3])
    rep = reproject(G, d, INTR, ii, jj, jacobians=True)
    Gij = G[jj] @ se3.inverse(G[ii])
    X = backproject_inverse_depth(cell_grid(12, 16, d.dtype, d.device).expand(5, 12, 16, 2), d[ii], INTR)
    Xj = torch.einsum("eab,ehwb->ehwa", Gij, X)
    Jp = project_homogeneous_jacobian(Xj, INTR)
    Jj = Jp @ action_jacobian_homogeneous(Xj)
    torch.testing.assert_close(rep.Jj, Jj)
    torch.testing.assert_close(rep.Ji, -(Jj @ se3.adjoint(Gij)[:, None, None]))
    torch.testing.assert_close(rep.Jd, (Jp @ Gij[:, None, None, :, 3:4])[..., 0])


def test_planar_jacobians_are_the_same_entries_in_the_planar_layout():
    """reproject(planar=True): Jj [E, 6, 2, h*w] and Jd [E, 2, h*w] hold exactly the cells' Jacobians of the default
    layout (which the finite-difference test above checks)."""
    gen = torch.Generator().manual_seed(7)
    G = _random_poses(3, gen, 0.2)
    d = torch.rand(3, 6, 8, generator=gen, dtype=torch.float64) * 0.8 + 0.1
    ii, jj = torch.tensor([0, 1, 2, 2]), torch.tensor([1, 2, 0, 1])
    ref = reproject(G, d, INTR, ii, jj, jacobians=True)
    pl = reproject(G, d, INTR, ii, jj, jacobians=True, planar=True)
    assert pl.Ji is None and pl.Jj.shape == (4, 6, 2, 48) and pl.Jd.shape == (4, 2, 48)
    torch.testing.assert_close(pl.Jj, ref.Jj.reshape(4, 48, 2, 6).permute(0, 3, 2, 1), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(pl.Jd, ref.Jd.reshape(4, 48, 2).permute(0, 2, 1), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(pl.coords, ref.coords)
    torch.testing.assert_close(pl.Ad, ref.Ad)
