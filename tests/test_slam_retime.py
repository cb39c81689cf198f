"""Depth re-timing: a depth image taken off the colour instant, moved there with the camera's velocity, matches the
depth a camera at the colour instant would have seen (ray-cast oracle on a tilted plane)."""
from __future__ import annotations

import numpy as np
import torch

from dgslam.geometry import se3
from dgslam.geometry.camera import Intrinsics
from dgslam.slam.retime import body_velocity, retime_depth

INTR = Intrinsics(80.0, 80.0, 39.5, 29.5, 80, 60)
N = np.array([0.2, -0.1, 1.0]) / np.linalg.norm([0.2, -0.1, 1.0])  # plane n . x = 2 (world)


def _raycast(T_wc: np.ndarray) -> torch.Tensor:
    v, u = np.mgrid[0:60, 0:80].astype(np.float64)
    rays = np.stack([(u - INTR.cx) / INTR.fx, (v - INTR.cy) / INTR.fy, np.ones_like(u)], -1)
    R, t = T_wc[:3, :3], T_wc[:3, 3]
    s = (2.0 - N @ t) / (rays @ (R.T @ N))
    return torch.as_tensor(s)  # z-depth (rays have z = 1)


def test_body_velocity_round_trip():
    xi = torch.tensor([0.3, -0.1, 0.2, 0.5, -0.8, 0.3], dtype=torch.float64)
    prev = se3.se3_exp(torch.tensor([0.1, 0.0, 0.0, 0.0, 0.2, 0.0], dtype=torch.float64))
    last = prev @ se3.se3_exp(xi * 0.033)
    torch.testing.assert_close(body_velocity(prev, last, 0.033), xi, rtol=1e-9, atol=1e-9)


def test_retimed_depth_matches_the_depth_at_the_colour_instant():
    vel = torch.tensor([0.2, 0.05, -0.1, 0.3, 0.9, -0.2], dtype=torch.float64)  # ~55 deg/s
    T_c = se3.se3_exp(torch.tensor([0.05, 0.02, 0.0, 0.02, -0.03, 0.01], dtype=torch.float64))
    dt = -0.03  # depth 30 ms before the colour
    T_d = T_c @ se3.se3_exp(vel * dt)
    d_depth, d_colour = _raycast(T_d.numpy()), _raycast(T_c.numpy())
    out = retime_depth(d_depth, INTR, vel, dt)
    inner = torch.zeros_like(out, dtype=torch.bool)
    inner[5:-5, 5:-5] = True
    ok = inner & (out > 0)
    assert float(ok.float().sum() / inner.sum()) > 0.9  # few splatting holes
    err_after = (out - d_colour)[ok].abs()
    err_before = (d_depth - d_colour)[ok].abs()
    # what is left is the nearest-pixel splatting (half a pixel of the plane's depth slope, ~2 mm here)
    assert float(err_after.median()) < 0.4 * float(err_before.median()), (err_after.median(), err_before.median())
    assert float(err_after.median()) < 3e-3
    assert float(err_before.median()) > 5e-3  # the test moves the camera enough to matter
    # no offset: unchanged
    assert torch.equal(retime_depth(d_depth, INTR, vel, 0.0), d_depth)


def test_frame_inputs_rectify_the_rolling_shutter_at_the_tracked_rotation():
    """data.readout_ms in the loop: with two tracked poses turning at 2 rad/s the colour is rectified exactly as
    dgslam.geometry.rolling_shutter.rectify does at that rotation; at 0 ms (or no motion) it is left alone."""
    from dgslam.data.frame import Frame
    from dgslam.geometry.rolling_shutter import rectify
    from dgslam.slam.frame_input import FrameInputs
    from dgslam.slam.trajectory import OnlineTrajectory

    intr = Intrinsics(fx=100.0, fy=100.0, cx=31.5, cy=23.5, width=64, height=48)
    rng = np.random.default_rng(0)
    rgb = rng.random((48, 64, 3)).astype(np.float32)
    depth = np.full((48, 64), 2.0, np.float32)
    traj = OnlineTrajectory()
    w = torch.tensor([0.0, 2.0, 0.0], dtype=torch.float64)
    traj.commit(0, 0.0, torch.eye(4, dtype=torch.float64))
    traj.commit(1, 0.1, se3.se3_exp(torch.cat([torch.zeros(3, dtype=torch.float64), 0.1 * w])))
    frame = Frame(2, 0.2, rgb, depth, intr, name="x")
    got = FrameInputs(intr, torch.device("cpu"), False, None, True, readout_s=0.03).prepare(frame, traj)
    want = rectify(torch.from_numpy(rgb).permute(2, 0, 1), intr, w, 0.03)
    torch.testing.assert_close(got.rgb, want, atol=1e-6, rtol=0)
    assert float((got.rgb - torch.from_numpy(rgb).permute(2, 0, 1)).abs().max()) > 0.1
    same = FrameInputs(intr, torch.device("cpu"), False, None, True, readout_s=0.0).prepare(frame, traj)
    torch.testing.assert_close(same.rgb, torch.from_numpy(rgb).permute(2, 0, 1))


def test_replay_gives_the_filler_the_images_the_tracker_saw():
    """The trajectory filler's second pass (frontend.refill) must see each frame as tracked: retimed depth and
    rectified colour at the velocity used then, not the raw images (nor the velocity at the end of the run)."""
    from dgslam.data.frame import Frame
    from dgslam.slam.frame_input import FrameInputs
    from dgslam.slam.trajectory import OnlineTrajectory

    intr = Intrinsics(fx=100.0, fy=100.0, cx=31.5, cy=23.5, width=64, height=48)
    rng = np.random.default_rng(1)
    rgb = rng.random((48, 64, 3)).astype(np.float32)
    depth = (1.5 + rng.random((48, 64))).astype(np.float32)
    traj = OnlineTrajectory()
    traj.commit(0, 0.0, torch.eye(4, dtype=torch.float64))
    traj.commit(1, 0.1, se3.se3_exp(torch.tensor([0.05, 0.0, 0.0, 0.0, 0.2, 0.0], dtype=torch.float64)))
    inputs = FrameInputs(intr, torch.device("cpu"), False, None, True, readout_s=0.03)
    frame = Frame(2, 0.2, rgb, depth, intr, name="x", depth_timestamp=0.21)
    got = inputs.prepare(frame, traj)
    traj.commit(2, 0.2, se3.se3_exp(torch.tensor([0.3, 0.0, 0.0, 0.0, 0.9, 0.0], dtype=torch.float64)))  # moves on
    again = inputs.replay(frame)
    torch.testing.assert_close(torch.from_numpy(again.rgb).permute(2, 0, 1), got.rgb, atol=0, rtol=0)
    torch.testing.assert_close(torch.from_numpy(again.depth), got.depth, atol=0, rtol=0)
    assert not np.array_equal(again.rgb, rgb) and not np.array_equal(again.depth, depth)
    restored = FrameInputs(intr, torch.device("cpu"), False, None, True, readout_s=0.03)
    restored.load_state_dict(inputs.state_dict())  # a resumed run's filler too
    np.testing.assert_array_equal(restored.replay(frame).rgb, again.rgb)
    unseen = Frame(0, 0.0, rgb, depth, intr, name="y")
    assert inputs.replay(unseen).rgb is rgb  # frame 0 had no velocity: as read


def test_velocity_span_reaches_back_that_many_rows():
    from dgslam.slam.trajectory import OnlineTrajectory

    traj = OnlineTrajectory()
    assert traj.last_two(3) is None
    for k in range(5):
        traj.commit(k, 0.1 * k, torch.eye(4, dtype=torch.float64) * (k + 1))
    assert [a for a, _ in traj.last_two()] == [0.30000000000000004, 0.4]
    assert [round(a, 6) for a, _ in traj.last_two(3)] == [0.1, 0.4]
    assert [round(a, 6) for a, _ in traj.last_two(10)] == [0.0, 0.4]  # fewer rows: from the first
