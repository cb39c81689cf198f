"""The open3d_dense peer of bench_tracking (Open3D's dense SLAM) on short clips, and the per-frame RPE medians of the
benchmark rows and metrics.json against a brute-force oracle (and evo, when installed)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dgslam.data.frame import Frame
from dgslam.eval.ate import ate
from dgslam.eval import frontend_bench
from dgslam.eval.frontend_bench import LoadedSequence, load, tum_camera
from dgslam.eval.open3d_dense import Open3DDenseConfig, sequence_depth_max, track_dense
from dgslam.eval.rpe import consecutive_rpe_medians
from dgslam.eval.run_eval import frame_drift_metrics
from dgslam.eval.trajectory import Trajectory, read_trajectory
from dgslam.geometry.camera import Intrinsics

pytest.importorskip("open3d")
REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "tum_fr1_rpy_head100"


def pose(rotvec, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


# ----------------------------------------------------------------------------- a box room, ray cast in numpy
ROOM_LO, ROOM_HI = np.array([-1.6, -1.2, -0.5]), np.array([1.4, 1.0, 2.8])  # metres, an axis-aligned room
BOX_LO, BOX_HI = np.array([-0.5, 0.2, 1.4]), np.array([0.1, 1.0, 2.0])  # a crate on the floor (y down)


def _slab(o, d, lo, hi):
    """Entry and exit ray parameters of the box [lo, hi] for rays ``o [3] + s d [N, 3]``."""
    with np.errstate(divide="ignore", invalid="ignore"):
        a, b = (lo - o) / d, (hi - o) / d
    return np.max(np.minimum(a, b), 1), np.min(np.maximum(a, b), 1)


def box_room_frames(n: int = 10, W: int = 160, H: int = 120) -> tuple[list[Frame], np.ndarray]:
    """``n`` frames of a camera moving ~1 cm and ~0.6 deg per frame in the room; (frames, GT camera-to-world poses)."""
    K = Intrinsics(fx=130.0, fy=130.0, cx=(W - 1) / 2, cy=(H - 1) / 2, width=W, height=H)
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    rays = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u, float)], -1).reshape(-1, 3)
    frames, poses = [], []
    for k in range(n):
        T = pose([0.05 + 0.006 * k, 0.3 - 0.01 * k, 0.004 * k], [0.2 - 0.012 * k, -0.1 + 0.006 * k, 0.01 * k])
        o, d = T[:3, 3], rays @ T[:3, :3].T  # world rays; the z component of ``rays`` is 1: s = z-depth
        _, wall = _slab(o, d, ROOM_LO, ROOM_HI)  # inside the room: the exit is the wall
        near, far = _slab(o, d, BOX_LO, BOX_HI)
        s = np.where((near > 0) & (near <= far), np.minimum(near, wall), wall)
        depth = s.reshape(H, W).astype(np.float32)
        p = o + d * s[:, None]
        shade = (0.4 + 0.3 * np.sin(4 * p[:, 0]) * np.cos(3 * p[:, 1] + p[:, 2])).reshape(H, W)
        rgb = np.repeat(shade[..., None], 3, -1).astype(np.float32)
        frames.append(Frame(k, 10.0 + k / 30, rgb, depth, K, name=f"{k:04d}"))
        poses.append(T)
    return frames, np.stack(poses)


def _check_peer(seq: LoadedSequence, tmp_path: Path, max_ate_m: float, monkeypatch) -> None:
    """The trajectory file reads back as the returned poses; ATE and per-frame RPE small; the benchmark row of
    those poses (the run is not repeated: with several OpenMP threads its poses vary in the last digits)."""
    traj = tmp_path / "open3d_dense.txt"
    res = track_dense(seq.frames, Open3DDenseConfig(), traj)
    back = read_trajectory(traj)
    np.testing.assert_allclose(back.timestamps, [f.timestamp for f in seq.frames], atol=1e-6)
    np.testing.assert_allclose(back.poses, res.poses, atol=1e-6)
    np.testing.assert_allclose(res.poses[0], np.eye(4))  # the world is frame 0's camera
    assert res.failed == []
    r = ate(seq.gt, back, align="se3")
    assert r.stats["n"] == len(seq.frames) and r.stats["rmse"] < max_ate_m, r.stats
    m = consecutive_rpe_medians(seq.gt, back)
    assert m["rpe_trans_m_median"] < 0.01 and m["rpe_rot_deg_median"] < 1.0, m

    monkeypatch.setattr(frontend_bench, "track_dense", lambda frames, cfg, path: res)
    row = frontend_bench.run_open3d_dense(seq, Open3DDenseConfig())
    assert row.method == "open3d_dense" and row.frames == len(seq.frames) and row.fps > 0
    assert row.ate_rmse_m == pytest.approx(r.stats["rmse"], abs=1e-6)
    assert row.rpe_rot_deg_median == pytest.approx(m["rpe_rot_deg_median"], abs=1e-4)
    assert row.rpe_trans_m_median == pytest.approx(m["rpe_trans_m_median"], abs=1e-6)
    assert {"method", "sequence", "masks", "ate_rmse_m", "fps", "frames", "rpe_rot_deg_median",
            "rpe_trans_m_median"} <= set(row.json())


def test_peer_tracks_a_box_room(tmp_path, monkeypatch):
    frames, gt = box_room_frames()
    seq = LoadedSequence("box_room", frames, Trajectory(np.array([f.timestamp for f in frames]), gt), None)
    _check_peer(seq, tmp_path, 0.01, monkeypatch)


@pytest.mark.skipif(not REAL.is_dir(), reason="../shared/data/tum_fr1_rpy_head100 absent")
def test_peer_on_ten_real_frames(tmp_path, monkeypatch):
    seq = load(REAL, REAL.name, tum_camera(REAL, "fr1"), (320, 240), True, 10, False)
    _check_peer(seq, tmp_path, 0.03, monkeypatch)


def test_depth_max_rule():
    frames, _ = box_room_frames(3)
    d = np.concatenate([f.depth.ravel() for f in frames])
    cfg = Open3DDenseConfig()
    assert sequence_depth_max(frames, cfg) == pytest.approx(min(1.2 * np.percentile(d, 99), 4.0))
    assert sequence_depth_max(frames, Open3DDenseConfig(depth_max=2.5)) == 2.5
    assert sequence_depth_max(frames, Open3DDenseConfig(depth_max_cap=1.0)) == 1.0
    with pytest.raises(ValueError):
        Open3DDenseConfig(depth_max=0.05)


# ----------------------------------------------------------------------------- per-frame RPE medians
def random_pair(n: int = 80, seed: int = 0):
    """A random GT trajectory and an estimate whose every relative motion carries a known perturbation ``D_i``,
    expressed in another world frame: (gt, est, rotation angles of D_i deg [n-1], translations of D_i m [n-1])."""
    rng = np.random.default_rng(seed)
    Q = [pose(rng.normal(0, 1, 3), rng.normal(0, 1, 3))]
    for _ in range(n - 1):
        Q.append(Q[-1] @ pose(rng.normal(0, 0.03, 3), rng.normal(0, 0.02, 3)))
    P, angles, trans = [pose(rng.normal(0, 1, 3), rng.normal(0, 1, 3)) @ Q[0]], [], []
    for i in range(n - 1):
        D = pose(rng.normal(0, 0.01, 3), rng.normal(0, 0.004, 3))
        P.append(P[-1] @ np.linalg.inv(Q[i]) @ Q[i + 1] @ D)
        angles.append(np.degrees(np.linalg.norm(Rotation.from_matrix(D[:3, :3]).as_rotvec())))
        trans.append(np.linalg.norm(D[:3, 3]))
    t = 100.0 + np.arange(n) / 30
    return Trajectory(t, np.stack(Q)), Trajectory(t, np.stack(P)), np.array(angles), np.array(trans)


def brute_force_medians(gt: Trajectory, est: Trajectory) -> tuple[float, float]:
    """Loop over consecutive pairs (same timestamps assumed): median rotation angle (deg) and translation (m)."""
    rot, tr = [], []
    for i in range(len(gt) - 1):
        Q = np.linalg.inv(gt.poses[i]) @ gt.poses[i + 1]
        P = np.linalg.inv(est.poses[i]) @ est.poses[i + 1]
        E = np.linalg.inv(Q) @ P
        rot.append(np.degrees(np.arccos(np.clip((np.trace(E[:3, :3]) - 1) / 2, -1, 1))))
        tr.append(np.linalg.norm(E[:3, 3]))
    return float(np.median(rot)), float(np.median(tr))


def test_rpe_medians_match_the_oracle_and_the_known_perturbations():
    gt, est, angles, trans = random_pair()
    m = consecutive_rpe_medians(gt, est)
    rot, tr = brute_force_medians(gt, est)
    assert m["rpe_rot_deg_median"] == pytest.approx(rot, abs=1e-6)
    assert m["rpe_trans_m_median"] == pytest.approx(tr, abs=1e-9)
    assert m["rpe_rot_deg_median"] == pytest.approx(np.median(angles), abs=1e-6)
    assert m["rpe_trans_m_median"] == pytest.approx(np.median(trans), abs=1e-9)
    assert frame_drift_metrics(gt, est, 0.02) == pytest.approx(m)
    assert frame_drift_metrics(None, est, 0.02) == {"rpe_rot_deg_median": None, "rpe_trans_m_median": None}
    assert frame_drift_metrics(gt, est.subset([0]), 0.02)["rpe_trans_m_median"] is None  # one pose: no pair


def test_rpe_medians_match_evo(tmp_path):
    pytest.importorskip("evo")
    from evo.core import metrics, sync
    from evo.tools import file_interface

    from dgslam.eval.trajectory import write_trajectory

    gt, est, _, _ = random_pair(seed=1)
    write_trajectory(tmp_path / "gt.txt", gt)
    write_trajectory(tmp_path / "est.txt", est)
    ref, es = sync.associate_trajectories(file_interface.read_tum_trajectory_file(str(tmp_path / "gt.txt")),
                                          file_interface.read_tum_trajectory_file(str(tmp_path / "est.txt")), max_diff=0.02)
    m = consecutive_rpe_medians(read_trajectory(tmp_path / "gt.txt"), read_trajectory(tmp_path / "est.txt"))
    for rel, key in ((metrics.PoseRelation.rotation_angle_deg, "rpe_rot_deg_median"),
                     (metrics.PoseRelation.translation_part, "rpe_trans_m_median")):
        r = metrics.RPE(rel, delta=1, delta_unit=metrics.Unit.frames, all_pairs=True)
        r.process_data((ref, es))
        assert m[key] == pytest.approx(float(r.get_statistic(metrics.StatisticsType.median)), abs=1e-6), key


def test_bench_slam_rows_carry_the_medians(tmp_path):
    from dgslam.sweep.jobs import table
    from dgslam.sweep.runner import Task, row_from_run

    task = Task(sequence="tum/x", variant="full", config="configs/base.yaml", out=str(tmp_path))
    assert row_from_run(task, tmp_path)["rpe_rot_deg_median"] is None  # no metrics.json yet
    (tmp_path / "metrics.json").write_text(json.dumps({"status": "done", "ate_rmse_m": 0.03, "frames": 5,
                                                       "rpe_rot_deg_median": 0.25, "rpe_trans_m_median": 0.004}))
    row = row_from_run(task, tmp_path)
    assert row["rpe_rot_deg_median"] == 0.25 and row["rpe_trans_m_median"] == 0.004
    assert "0.250 / 4.00" in table([row])


def test_metrics_json_gets_the_medians(tmp_path):
    """evaluate_run writes the two medians into metrics.json: values with ground truth, None without."""
    from types import SimpleNamespace

    from dgslam.data.frame import GroundTruth
    from dgslam.eval.run_eval import evaluate_run
    from dgslam.eval.trajectory import write_trajectory

    gt, est, angles, trans = random_pair(20, seed=2)
    write_trajectory(tmp_path / "traj_est.txt", est)
    got: dict = {}
    writer = SimpleNamespace(dir=tmp_path, cfg=SimpleNamespace(eval=SimpleNamespace(align="se3", max_dt=0.02)),
                             write_metrics=lambda **kw: got.update(kw))
    evaluate_run(writer, SimpleNamespace(ground_truth=GroundTruth(gt.timestamps, gt.poses), path=tmp_path))
    assert got["rpe_rot_deg_median"] == pytest.approx(np.median(angles), abs=1e-5)
    assert got["rpe_trans_m_median"] == pytest.approx(np.median(trans), abs=1e-8)
    assert "ate_rmse_m" in got and "rpe_trans_m_per_s" not in got  # 20 frames < 1 s: TUM's drift says rpe_error
    got.clear()
    evaluate_run(writer, SimpleNamespace(ground_truth=None, path=tmp_path))
    assert got == {"rpe_rot_deg_median": None, "rpe_trans_m_median": None}
