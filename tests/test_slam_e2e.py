"""End to end: DG-SLAM on a tiny synthetic sequence writes every output with a bounded ATE, and its result does not
depend on the loader's ground truth (which the pipeline never receives)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from dgslam.data import load_sequence
from dgslam.data.frame import Frame, GroundTruth
from dgslam.slam.run import load_run_config, run_from_config

TINY = [
    "data.synthetic_frames=16",
    "data.resize=null",
    "data.synthetic_overrides=[sensor.width=160, sensor.height=120]",
    "mapping.iters=4",
    "tracking.iters=5",
    "output.save_every=5",
    "frontend.filter_thresh=4.0",  # working-res pixels: at 160x120 the default admits too few keyframes
]


def _cfg(tmp_path, name):
    ov = TINY + [f"data.cache_dir={tmp_path.parent / 'synthetic_cache'}"]
    return load_run_config("configs/synthetic_slam/walking_xyz.yaml", ov, out=str(tmp_path / name))


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("slam")
    cfg = _cfg(base, "run")
    m = run_from_config(cfg, progress=False)
    # the same run with the loader's ground truth replaced by garbage
    cfg2 = _cfg(base, "garbage")
    seq = load_sequence(cfg2.data)
    rng = np.random.default_rng(0)
    poses = rng.normal(size=seq.ground_truth.poses.shape) * 100.0
    seq.ground_truth = GroundTruth(seq.ground_truth.timestamps, poses, seq.ground_truth.valid)
    m2 = run_from_config(cfg2, progress=False, sequence=seq)
    return cfg, m, cfg2, m2


def test_every_output_is_written(runs):
    cfg, m, _, _ = runs
    out = __import__("pathlib").Path(cfg.output.dir)
    for name in ("config.yaml", "log.txt", "metrics.json", "traj_est.txt", "traj_keyframes.txt", "map.ply", "mesh.ply"):
        assert (out / name).is_file(), name
    assert list((out / "keyframes").glob("*_render.png")) and list((out / "preview").glob("*.png"))
    lines = [ln for ln in (out / "traj_est.txt").read_text().splitlines() if ln and not ln.startswith("#")]
    assert len(lines) == 16  # every frame
    disk = json.loads((out / "metrics.json").read_text())
    assert disk["status"] == "done" and disk["frames"] == 16 and disk["keyframes"] >= 2
    assert disk["num_gaussians"] > 100
    for key in ("ate_rmse_m", "psnr", "recon", "fps", "peak_mb"):
        assert disk.get(key) is not None, key


def test_ate_is_bounded(runs):
    _, m, _, _ = runs
    assert m["ate_rmse_m"] < 0.05, m["ate_rmse_m"]


def test_ground_truth_garbage_does_not_change_the_result(runs):
    cfg, _, cfg2, m2 = runs
    a = (__import__("pathlib").Path(cfg.output.dir) / "traj_est.txt").read_bytes()
    b = (__import__("pathlib").Path(cfg2.output.dir) / "traj_est.txt").read_bytes()
    assert a == b
    assert m2["ate_rmse_m"] > 1.0  # the garbage only shows in the evaluation


def test_frames_carry_no_ground_truth():
    import dataclasses

    names = {f.name for f in dataclasses.fields(Frame)}
    assert not names & {"pose", "gt_pose", "ground_truth", "T_wc"}


@pytest.mark.slow
def test_bad_ground_truth_never_stops_the_run(tmp_path):
    """Ground truth is for scoring only: a non-finite row is left out of the score; an unusable file leaves the run
    unscored, with the reason in metrics.json; the trajectory is the same either way."""
    import shutil

    pytest.importorskip("evo")
    seq = load_sequence(_cfg(tmp_path, "gen").data)
    folder = tmp_path / "tum_copy"
    shutil.copytree(seq.path, folder)
    gt = folder / "groundtruth.txt"
    rows = gt.read_text().splitlines()
    first = next(i for i, ln in enumerate(rows) if ln and not ln.startswith("#"))
    tum = ["data.dataset=tum", "data.root=/", f"data.sequence={folder}", "data.resize=null", "mapping.iters=4",
           "frontend.filter_thresh=4.0", "output.mesh=false", "masks.semantic.provider=none"]
    out = {}
    for name, text in (("nan_row", rows[: first + 2] + [rows[first + 2].split()[0] + " nan 0 0 0 0 0 1"] + rows[first + 3:]),
                       ("unusable", ["1.0 not a pose"])):
        gt.write_text("\n".join(text) + "\n")
        cfg = load_run_config("configs/base.yaml", tum, out=str(tmp_path / name))
        out[name] = run_from_config(cfg, progress=False)
    # the bad row is left out of the score: evo's SE(3)-aligned ATE over the good rows alone (the run's own value, not
    # a bound on it: without a semantic prior this 16-frame clip tracks to 3-9 cm depending on the CPU's float path)
    m = out["nan_row"]
    assert m["status"] == "done" and m["ate"]["n"] == 15 and np.isfinite(m["ate_rmse_m"])
    from evo.core import metrics, sync
    from evo.tools import file_interface

    good = tmp_path / "groundtruth_good.txt"
    good.write_text("\n".join(rows[: first + 2] + rows[first + 3:]) + "\n")
    ref = file_interface.read_tum_trajectory_file(str(good))
    est = file_interface.read_tum_trajectory_file(str(tmp_path / "nan_row" / "traj_est.txt"))
    ref, est = sync.associate_trajectories(ref, est, max_diff=0.02)
    est.align(ref, correct_scale=False)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    assert len(ape.error) == 15
    assert abs(m["ate_rmse_m"] - float(ape.get_statistic(metrics.StatisticsType.rmse))) < 1e-6
    assert out["unusable"]["status"] == "done" and out["unusable"].get("ate_rmse_m") is None
    assert "groundtruth.txt:1" in out["unusable"]["ate_error"]
    a = (tmp_path / "nan_row" / "traj_est.txt").read_bytes()
    b = (tmp_path / "unusable" / "traj_est.txt").read_bytes()
    assert a == b


@pytest.mark.slow
def test_first_ctrl_c_finishes_the_frame_and_keeps_the_partial_outputs(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    out = tmp_path / "run"
    ov = [o for o in TINY if not o.startswith("output.save_every")] + [
        "data.synthetic_frames=40", "output.save_every=2", f"data.cache_dir={tmp_path / 'cache'}"]
    proc = subprocess.Popen([sys.executable, "scripts/run_slam.py", "configs/synthetic_slam/walking_xyz.yaml", *ov,
                             "--out", str(out), "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=Path(__file__).resolve().parents[1])
    deadline = time.time() + 600
    while time.time() < deadline:
        m = out / "metrics.json"
        if m.is_file():
            try:
                if (json.loads(m.read_text()).get("frames") or 0) >= 6:
                    break
            except ValueError:
                pass
        if proc.poll() is not None:
            break
        time.sleep(0.2)
    assert proc.poll() is None, proc.communicate()
    os.kill(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err
    assert "interrupted after" in err
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "interrupted" and 6 <= m["frames"] < 40
    lines = [ln for ln in (out / "traj_est.txt").read_text().splitlines() if ln and not ln.startswith("#")]
    assert len(lines) == m["frames"]
    assert (out / "map.ply").is_file()
