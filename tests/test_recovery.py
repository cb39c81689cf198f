"""dgslam.tracking.recovery against known geometry: the consistency check passes true poses and fails wrong ones, the
RANSAC rigid fit recovers a known motion through outliers, unusable frames are told apart, and the relocaliser
finds a real Kinect frame's pose against an earlier frame (ground truth as the reference)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from dgslam.geometry import se3
from dgslam.geometry.camera import Intrinsics
from dgslam.tracking.recovery import (RecoveryConfig, Relocaliser, depth_consistency, frame_usable, ransac_rigid,
                                      rigid_fit)

W, H = 160, 120
INTR = Intrinsics(fx=130.0, fy=130.0, cx=79.5, cy=59.5, width=W, height=H)
SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "tum_fr1_rpy_head100"


def _box(T_wc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ray-cast depth and grey levels of the inside of a 4 x 3 x 6 m room with a smooth texture on its walls
    (camera-to-world ``T_wc``)."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = np.stack([(u - INTR.cx) / INTR.fx, (v - INTR.cy) / INTR.fy, np.ones_like(u)], -1)
    d = rays @ T_wc[:3, :3].T
    o = T_wc[:3, 3]
    lo, hi = np.array([-2.0, -1.5, -1.0]), np.array([2.0, 1.5, 5.0])
    s = np.full((H, W), np.inf)
    for ax in range(3):
        for b in (lo[ax], hi[ax]):
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (b - o[ax]) / d[..., ax]
            s = np.where((t > 0) & (t < s), t, s)
    p = o + s[..., None] * d
    cells = np.floor(p / 0.15).astype(np.int64) % 64  # a random grey per 15 cm cell of the walls (no periodicity)
    grey = np.random.default_rng(0).uniform(0.1, 0.9, (64, 64, 64))[cells[..., 0], cells[..., 1], cells[..., 2]]
    return s.astype(np.float32), grey.astype(np.float32)  # rays have z = 1 in the camera: s is the depth


def _pose(x=0.0, yaw=0.0, z=0.0, roll=0.0):
    return se3.se3_exp(torch.tensor([x, 0.0, z, 0.0, yaw, roll], dtype=torch.float64)).numpy()


def test_consistency_passes_the_true_pose_and_fails_wrong_ones():
    cfg = RecoveryConfig()
    A, B = _pose(), _pose(0.1, 0.1)
    (da, ga), (db, gb) = ((torch.from_numpy(x) for x in _box(P)) for P in (A, B))

    def check(P, ref_static=None, photometric=True):
        return depth_consistency(db, None, torch.from_numpy(P), da, ref_static, torch.from_numpy(A), INTR, INTR, cfg,
                                 grey=gb if photometric else None, ref_grey=ga if photometric else None)

    good = check(B)
    assert good.passes(cfg) and good.consistent > 0.95 and good.overlap > 0.8 and good.photometric > 0.8
    # 30 cm sideways, 60 cm forwards, 14 deg of yaw, 20 deg of roll: in this bare box room depth alone misses some
    # (a slide along a wall, a yaw that keeps floor and ceiling on themselves), the grey levels do not
    wrong = [_pose(0.4, 0.1), _pose(0.1, 0.1, 0.6), _pose(0.1, 0.35), _pose(0.1, 0.1, roll=0.35)]
    assert not check(_pose(0.1, 0.1, 1.2), photometric=False).passes(cfg)  # 1.2 m forwards: depth alone suffices
    for P in wrong:
        assert not check(P).passes(cfg), check(P)
    # no overlap at all: a camera looking the other way
    assert not check(_pose(0.0, np.pi)).passes(cfg)
    # dynamic pixels of the reference are left out
    c = check(B, ref_static=torch.zeros(H, W, dtype=torch.bool))
    assert c.overlap == 0.0 and not c.passes(cfg)


def test_ransac_rigid_recovers_a_known_motion_through_outliers():
    rng = np.random.default_rng(0)
    T = _pose(0.3, 0.4)
    A = rng.uniform(-2, 2, (400, 3)) + [0, 0, 3]
    B = A @ T[:3, :3].T + T[:3, 3] + rng.normal(0, 0.002, (400, 3))
    B[:120] = rng.uniform(-2, 2, (120, 3))  # 30 % outliers
    est, inl = ransac_rigid(A, B, iters=200, threshold=0.02)
    assert inl[120:].mean() > 0.98 and inl[:120].mean() < 0.05
    assert np.abs(est - T).max() < 5e-3
    np.testing.assert_allclose(rigid_fit(A[120:], A[120:] @ T[:3, :3].T + T[:3, 3]), T, atol=1e-9)


def test_unusable_frames():
    cfg = RecoveryConfig()
    rgb = torch.rand(3, H, W)
    depth = torch.full((H, W), 2.0)
    assert frame_usable(rgb, depth, cfg)[0]
    assert not frame_usable(torch.zeros(3, H, W), depth, cfg)[0]
    ok, why = frame_usable(rgb, torch.zeros(H, W), cfg)
    assert not ok and "valid depth" in why
    dim = torch.full((3, H, W), 0.15) + 0.005 * torch.randn(3, H, W)  # a covered lens: dim, almost flat
    assert not frame_usable(dim, depth, cfg)[0]


@pytest.mark.skipif(not SHARED.is_dir(), reason=f"real TUM frames not available ({SHARED})")
def test_relocaliser_finds_a_real_frame_against_an_earlier_one():
    """fr1/rpy frame 88 (the camera came back after swinging 98 deg away) against frame 4: the pose from flow +
    RANSAC is within 3 cm / 1.5 deg of the ground truth's relative pose."""
    from dgslam.data.tum import TUMSequence
    from dgslam.mapping.keyframe import downscale_images, downscale_intrinsics

    seq = TUMSequence(SHARED, camera="fr1", resize=[320, 240])
    intr = downscale_intrinsics(seq.intrinsics, 2)

    def get(i):
        f = seq[i]
        rgb = torch.from_numpy(f.rgb).permute(2, 0, 1).float()
        d = torch.from_numpy(f.depth).float()
        return downscale_images(rgb, d, torch.ones_like(d, dtype=torch.bool), 2)

    kf, fr = get(4), get(88)
    P = seq.ground_truth.poses
    kf_pose = torch.from_numpy(P[4])
    out = Relocaliser(RecoveryConfig()).match(fr[0], fr[1], fr[2], kf[0], kf[1], kf[2], kf_pose, intr)
    assert out is not None
    pose, inliers = out
    E = np.linalg.inv(P[88]) @ pose.numpy()
    assert np.linalg.norm(E[:3, 3]) < 0.03
    assert np.degrees(np.arccos(np.clip((np.trace(E[:3, :3]) - 1) / 2, -1, 1))) < 1.5
    chk = depth_consistency(fr[1], None, pose, kf[1], None, kf_pose, intr, intr, RecoveryConfig())
    assert chk.passes(RecoveryConfig(), RecoveryConfig().confirm_consistent)
