"""ATE / RPE agree with evo (its Python API, and its CLI once each) to 1e-6 on several trajectory pairs."""
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from dgslam.eval import Trajectory, ate, read_trajectory, rpe, write_trajectory
from dgslam.geometry import se3

evo = pytest.importorskip("evo")
from evo.core import metrics, sync  # noqa: E402
from evo.tools import file_interface  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
MAX_DT = 0.02


def smooth_gt(n=600, hz=100.0, seed=0) -> Trajectory:
    """A smooth 100 Hz ground truth: sinusoidal positions and rotations (camera-to-world)."""
    rng = np.random.default_rng(seed)
    t = 1305031000.0 + np.arange(n) / hz
    s = (t - t[0])[:, None]
    f = rng.uniform(0.1, 0.6, (1, 6))
    ph = rng.uniform(0, 6.28, (1, 6))
    amp = np.array([[1.0, 0.7, 0.3, 0.4, 0.5, 0.3]])
    xi = amp * np.sin(2 * np.pi * f * s + ph)
    P = se3.se3_exp(torch.as_tensor(xi)).numpy()
    return Trajectory(t, P)


def perturb(gt: Trajectory, rng, hz=30.0, noise_t=0.01, noise_r=0.01, T_left=None, scale=1.0, drop=0.0, jitter=0.003):
    """An estimate at ~hz sampled from gt rows, with noise, an optional world transform / scale and dropped frames."""
    step = int(round(100.0 / hz))
    idx = np.arange(0, len(gt), step)
    if drop:
        idx = idx[rng.random(len(idx)) > drop]
    P = gt.poses[idx].copy()
    noise = np.concatenate([rng.normal(0, noise_t, (len(idx), 3)), rng.normal(0, noise_r, (len(idx), 3))], 1)
    P = se3.se3_exp(torch.as_tensor(noise)).numpy() @ P
    P[:, :3, 3] *= scale
    if T_left is not None:
        P = T_left[None] @ P
    t = gt.timestamps[idx] + rng.uniform(-jitter, jitter, len(idx))
    return Trajectory(t, P)


def big_transform():
    return se3.se3_exp(torch.tensor([1.5, -2.0, 0.7, 0.9, -1.7, 2.4], dtype=torch.float64)).numpy()


def cases():
    rng = np.random.default_rng(42)
    gt = smooth_gt()
    offset = np.eye(4)
    offset[:3, 3] = [3.0, -1.0, 0.5]
    gt_gappy = gt.subset(np.r_[0:200, 260:600])  # ground truth with a gap
    return {
        "noisy": (gt, perturb(gt, rng)),
        "rotated": (gt, perturb(gt, rng, T_left=big_transform())),
        "offset": (gt, perturb(gt, rng, T_left=offset, noise_t=0.03)),
        "missing_frames": (gt_gappy, perturb(gt, rng, drop=0.3, T_left=big_transform())),
        "scaled": (gt, perturb(gt, rng, scale=0.6, T_left=big_transform())),
    }


def _evo_pair(tmp_path: Path, gt: Trajectory, est: Trajectory, name: str):
    g, e = tmp_path / f"{name}_gt.txt", tmp_path / f"{name}_est.txt"
    write_trajectory(g, gt)
    write_trajectory(e, est)
    ref = file_interface.read_tum_trajectory_file(str(g))
    es = file_interface.read_tum_trajectory_file(str(e))
    ref, es = sync.associate_trajectories(ref, es, max_diff=MAX_DT)
    return g, e, ref, es


@pytest.mark.parametrize("name", ["noisy", "rotated", "offset", "missing_frames", "scaled"])
@pytest.mark.parametrize("align", ["se3", "sim3", "none"])
def test_ate_matches_evo_api(tmp_path, name, align):
    gt, est = cases()[name]
    g, e, ref, es = _evo_pair(tmp_path, gt, est, name)
    if align != "none":
        es.align(ref, correct_scale=align == "sim3")
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, es))
    ours = ate(read_trajectory(g), read_trajectory(e), align=align, max_dt=MAX_DT)
    assert ours.stats["n"] == len(ape.error)
    for k in ("rmse", "mean", "median", "std", "min", "max"):
        assert abs(ours.stats[k] - float(ape.get_statistic(getattr(metrics.StatisticsType, k)))) < 1e-6, k


@pytest.mark.parametrize("name", ["noisy", "rotated", "missing_frames"])
@pytest.mark.parametrize("delta,all_pairs", [(1, True), (10, True), (7, False)])
def test_rpe_matches_evo_api(tmp_path, name, delta, all_pairs):
    gt, est = cases()[name]
    g, e, ref, es = _evo_pair(tmp_path, gt, est, name)
    ours = rpe(read_trajectory(g), read_trajectory(e), delta=delta, all_pairs=all_pairs, max_dt=MAX_DT)
    for rel, st in ((metrics.PoseRelation.translation_part, ours.trans_stats), (metrics.PoseRelation.rotation_angle_deg, ours.rot_stats)):
        m = metrics.RPE(rel, delta=delta, delta_unit=metrics.Unit.frames, all_pairs=all_pairs)
        m.process_data((ref, es))
        assert st["n"] == len(m.error)
        for k in ("rmse", "mean", "median", "max"):
            assert abs(st[k] - float(m.get_statistic(getattr(metrics.StatisticsType, k)))) < 1e-6, (rel, k)


def _evo_bin(name: str) -> str:
    p = Path(sys.executable).parent / name
    return str(p) if p.exists() else (shutil.which(name) or pytest.skip(f"{name} not installed"))


def test_cli_agrees_with_evo_cli(tmp_path):
    """scripts/eval.py ate ... --json against `evo_ape tum gt est -a`, and rpe against `evo_rpe`."""
    import json

    gt, est = cases()["missing_frames"]
    g, e = tmp_path / "gt.txt", tmp_path / "est.txt"
    write_trajectory(g, gt)
    write_trajectory(e, est)
    r = subprocess.run([_evo_bin("evo_ape"), "tum", str(g), str(e), "-a", "--t_max_diff", str(MAX_DT),
                        "--save_results", str(tmp_path / "ape.zip"), "--no_warnings"], capture_output=True, text=True)  # fmt: skip
    assert r.returncode == 0, r.stderr
    evo_stats = file_interface.load_res_file(str(tmp_path / "ape.zip")).stats
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "eval.py"), "ate", str(g), str(e), "--json", str(tmp_path / "a.json")],
                       capture_output=True, text=True)  # fmt: skip
    assert r.returncode == 0, r.stderr
    ours = json.loads((tmp_path / "a.json").read_text())
    assert "rmse" in r.stdout and "median" in r.stdout
    for k in ("rmse", "mean", "median", "std", "min", "max"):
        assert abs(ours[k] - evo_stats[k]) < 1e-6, k
    r = subprocess.run([_evo_bin("evo_rpe"), "tum", str(g), str(e), "--delta", "5", "--delta_unit", "f", "--all_pairs",
                        "--t_max_diff", str(MAX_DT), "--save_results", str(tmp_path / "rpe.zip"), "--no_warnings"],
                       capture_output=True, text=True)  # fmt: skip
    assert r.returncode == 0, r.stderr
    evo_rpe = file_interface.load_res_file(str(tmp_path / "rpe.zip")).stats
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "eval.py"), "rpe", str(g), str(e), "--delta", "5",
                        "--json", str(tmp_path / "r.json")], capture_output=True, text=True)  # fmt: skip
    assert r.returncode == 0, r.stderr
    ours = json.loads((tmp_path / "r.json").read_text())["translation"]
    for k in ("rmse", "mean", "median", "std", "min", "max"):
        assert abs(ours[k] - evo_rpe[k]) < 1e-6, k


def test_drift_per_second_matches_evo_on_a_regular_estimate(tmp_path):
    """metrics.json's TUM drift figures (rpe_trans_m_per_s, rpe_rot_deg_per_s: every pair 1 s apart) against evo's
    RPE over 33 frames on a regular 33.3 Hz estimate (the same pairs), translation and rotation RMSE to 1e-6."""
    from dgslam.eval.run_eval import drift_metrics

    rng = np.random.default_rng(3)
    gt = smooth_gt()
    est = perturb(gt, rng, hz=100.0 / 3.0, jitter=0.0, T_left=big_transform())  # every 3rd 100 Hz row: 33.3 Hz
    g, e, ref, es = _evo_pair(tmp_path, gt, est, "drift")
    d = drift_metrics(read_trajectory(g), read_trajectory(e), MAX_DT)
    frames = 33  # 33 frames = 0.99 s, the pose nearest to 1 s later (within MAX_DT): the partner our rule picks
    for rel, key in ((metrics.PoseRelation.translation_part, "rpe_trans_m_per_s"),
                     (metrics.PoseRelation.rotation_angle_deg, "rpe_rot_deg_per_s")):
        m = metrics.RPE(rel, delta=frames, delta_unit=metrics.Unit.frames, all_pairs=True)
        m.process_data((ref, es))
        assert d["rpe_pairs"] == len(m.error)
        assert abs(d[key] - float(m.get_statistic(metrics.StatisticsType.rmse))) < 1e-6, key
    assert d["rpe_trans_m_per_s"] > 0.005 and d["rpe_rot_deg_per_s"] > 0.5  # the noise is there
    assert "rpe_error" in drift_metrics(gt.subset(np.arange(0, 50)), est.subset(np.arange(0, 10)), MAX_DT)
