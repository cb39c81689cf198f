"""Point-to-plane alignment (dgslam/geometry/point_plane.py) and the static TSDF (dgslam/mapping/tsdf.py).

Known geometry: the inside of an axis-aligned box room, its depth ray-cast exactly (ray-plane intersections); the
Jacobian against central finite differences; a known rigid motion recovered from depth alone.
"""
from __future__ import annotations

import math

import pytest
import torch

from dgslam.geometry.camera import Intrinsics
from dgslam.geometry.point_plane import align, associate, model_from_depth, residuals_and_jacobian
from dgslam.geometry.se3 import inverse, rotation_angle, se3_exp

INTR = Intrinsics(fx=110.0, fy=110.0, cx=79.5, cy=59.5, width=160, height=120)
LO = torch.tensor([-1.7, -1.2, -0.9], dtype=torch.float64)  # the room's corners (world, metres)
HI = torch.tensor([2.1, 1.4, 3.2], dtype=torch.float64)


def room_depth(pose_c2w: torch.Tensor, intr: Intrinsics = INTR) -> torch.Tensor:
    """``[h, w]`` depth of the box room seen from ``pose_c2w`` (camera inside it)."""
    v, u = torch.meshgrid(torch.arange(intr.height, dtype=torch.float64), torch.arange(intr.width, dtype=torch.float64),
                          indexing="ij")
    rc = torch.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, torch.ones_like(u)], -1)  # z = 1
    R, t = pose_c2w[:3, :3], pose_c2w[:3, 3]
    rw = rc @ R.T
    lam = torch.full(u.shape, math.inf, dtype=torch.float64)
    for axis in range(3):
        for bound in (LO[axis], HI[axis]):
            d = rw[..., axis]
            hit = (bound - t[axis]) / torch.where(d.abs() > 1e-12, d, torch.full_like(d, 1e-12))
            lam = torch.where((hit > 0) & (hit < lam), hit, lam)
    return lam  # rays have unit z in the camera: the parameter is the depth


def pose(t=(0.0, 0.0, 0.0), w=(0.0, 0.0, 0.0)) -> torch.Tensor:
    return se3_exp(torch.tensor([*t, *w], dtype=torch.float64))


def test_jacobian_matches_finite_differences():
    A = pose((0.1, -0.05, 0.2), (0.02, -0.1, 0.05))
    view = model_from_depth(room_depth(A), torch.ones(120, 160, dtype=torch.bool), INTR, A, max_step=0.2)
    B = A @ pose((0.01, 0.005, -0.01), (0.004, 0.01, -0.006))
    d = room_depth(B)
    from dgslam.geometry.point_plane import backproject

    p = backproject(d, INTR).reshape(-1, 3)[::37]
    r, J, ok = residuals_and_jacobian(view, p, B, max_distance=0.2)
    q, n, _ = associate(view, p @ B[:3, :3].T + B[:3, 3], 0.2)
    Tcw = inverse(B)
    eps = 1e-6
    num = torch.zeros_like(J)
    for k in range(6):
        e = torch.zeros(6, dtype=torch.float64)
        e[k] = eps
        rs = []
        for sgn in (1, -1):
            Twc = inverse(se3_exp(sgn * e) @ Tcw)
            rs.append(((p @ Twc[:3, :3].T + Twc[:3, 3] - q) * n).sum(-1))
        num[:, k] = (rs[0] - rs[1]) / (2 * eps)
    assert int(ok.sum()) > 100
    torch.testing.assert_close(J[ok], num[ok], atol=1e-6, rtol=1e-5)
    # and a wrong sign or a missing cross term would not pass
    assert not torch.allclose(-J[ok], num[ok], atol=1e-3)


@pytest.mark.parametrize("dof", ["full", "translation"])
def test_known_rigid_motion_recovered_from_depth_alone(dof):
    A = pose((0.05, 0.1, 0.3), (0.03, 0.2, -0.02))
    view = model_from_depth(room_depth(A), torch.ones(120, 160, dtype=torch.bool), INTR, A, max_step=0.2)
    delta = pose((0.02, -0.015, 0.025), (0.01, -0.015, 0.008) if dof == "full" else (0.0, 0.0, 0.0))
    B = A @ delta  # the true pose of the new frame
    d = room_depth(B)
    use = torch.ones_like(d, dtype=torch.bool)
    al = align(view, d, use, INTR, A, iters=20, max_distance=0.1, delta=0.01, dof=dof)
    err = inverse(B) @ al.pose
    assert float(err[:3, 3].norm()) < 5e-4, (dof, err)
    assert math.degrees(float(rotation_angle(err[:3, :3]))) < 0.03
    assert al.rmse < 1e-3 < al.start_rmse
    assert al.inliers > 0.9


def test_translation_only_keeps_the_rotation():
    A = pose((0.0, 0.0, 0.5))
    view = model_from_depth(room_depth(A), torch.ones(120, 160, dtype=torch.bool), INTR, A, max_step=0.2)
    B = A @ pose((0.01, 0.0, 0.0), (0.0, 0.02, 0.0))
    al = align(view, room_depth(B), torch.ones(120, 160, dtype=torch.bool), INTR, A, 10, 0.1, 0.01, "translation")
    torch.testing.assert_close(al.pose[:3, :3], A[:3, :3], atol=1e-12, rtol=0)


def test_masked_pixels_are_left_out():
    """A 'person' 0.6 m in front of the wall where the mask says dynamic moves nothing."""
    A = pose((0.0, 0.0, 0.2))
    view = model_from_depth(room_depth(A), torch.ones(120, 160, dtype=torch.bool), INTR, A, max_step=0.2)
    d = room_depth(A).clone()
    d[20:100, 50:110] -= 0.04  # a surface 4 cm in front (inside max_distance: it would pull the pose)
    use = torch.ones_like(d, dtype=torch.bool)
    use[20:100, 50:110] = False
    al = align(view, d, use, INTR, A, 10, 0.1, 0.01, "full")
    assert float((inverse(A) @ al.pose)[:3, 3].norm()) < 1e-6
    pulled = align(view, d, torch.ones_like(use), INTR, A, 10, 0.1, 0.01, "full")
    assert float((inverse(A) @ pulled.pose)[:3, 3].norm()) > 1e-3


def test_tsdf_model_tracks_a_known_motion_and_round_trips():
    pytest.importorskip("open3d")
    from dgslam.mapping.tsdf import StaticTSDF, TSDFConfig

    tsdf = StaticTSDF(TSDFConfig(voxel_size=0.01, block_count=8000, depth_max=5.0, weight_threshold=2.0))
    poses = [pose((0.02 * k, 0.0, 0.2), (0.0, 0.03 * k, 0.0)) for k in range(3)]
    for P in poses:
        tsdf.integrate(room_depth(P).float(), torch.ones(120, 160, dtype=torch.bool), INTR, P)
    A = poses[1]
    view = tsdf.view(INTR, A, max_step=0.2)
    ok = view.valid
    assert float(ok.float().mean()) > 0.9  # cast once, a third of the view is missing (dgslam/mapping/tsdf.py)
    # the cast surface lies on the room's walls, within a fraction of a voxel (uncorrected: about a voxel off)
    V = view.vertices[ok]
    dist = torch.minimum((V - LO).abs().min(-1).values, (V - HI).abs().min(-1).values)
    assert float(dist.median()) < 0.3 * tsdf.cfg.voxel_size
    B = A @ pose((0.03, -0.02, 0.025), (0.0, 0.0, 0.0))
    al = align(view, room_depth(B), torch.ones(120, 160, dtype=torch.bool), INTR, A, 20, 0.1, 0.01, "translation")
    # recovered to a fraction of a voxel (uncorrected conventions: about 2 cm off)
    assert float((inverse(B) @ al.pose)[:3, 3].norm()) < 0.3 * tsdf.cfg.voxel_size
    again = StaticTSDF(tsdf.cfg)
    again.load_state_dict(tsdf.state_dict())
    torch.testing.assert_close(again.view(INTR, A, 0.2).vertices, view.vertices, atol=0, rtol=0)


def test_geometric_refiner_aligns_a_keyframe_and_hands_on_its_information():
    """The loop's part (dgslam/tracking/geometric.py), model keyframes: a keyframe 2 cm off its true pose is put back
    (translation only), its information goes to the front end with geometry.prior_weight, and a frame without enough
    associations keeps the pose it came with."""
    from dgslam.render.config import RenderConfig
    from dgslam.tracking.config import GeometryConfig, TrackingConfig
    from dgslam.tracking.geometric import GeometricRefiner

    intr = Intrinsics(fx=220.0, fy=220.0, cx=159.5, cy=119.5, width=320, height=240)
    cfg = GeometryConfig(model="keyframes", keyframes=2, prior_weight=10.0, max_distance=0.1)
    ref = GeometricRefiner(cfg, TrackingConfig(downscale=2), RenderConfig(), intr)
    ones = torch.ones(240, 320, dtype=torch.bool)
    kfs = [(room_depth(P, intr).float(), ones, P) for P in (pose((0.0, 0.0, 0.2)), pose((0.03, 0.0, 0.2), (0, 0.05, 0)))]
    true = pose((0.05, 0.01, 0.25), (0.0, 0.08, 0.0))
    start = true @ pose((0.02, -0.01, 0.01))
    out = ref.refine(7, room_depth(true, intr).float(), ones, start, None, keyframes=kfs)
    assert float((inverse(true) @ out.pose)[:3, 3].norm()) < 2e-3 < float((inverse(true) @ start)[:3, 3].norm())
    assert out.write_back and out.prior_info is not None
    info = out.prior_info
    assert float(torch.linalg.eigvalsh(info[:3, :3]).min()) > 0 and float(info[3:].abs().max()) == 0  # translation only
    few = ones.clone()
    few[:, 40:] = False  # 12 % of the pixels: below geometry.min_inliers
    assert ref.refine(8, room_depth(true, intr).float(), few, start, None, keyframes=kfs) is None
