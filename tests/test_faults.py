"""Fault injection: the pipeline on a short synthetic sequence under each fault ends in its documented outcome (README
"When things go wrong"), never in a traceback.

| fault | outcome |
|---|---|
| truncated / zero-byte image, missing depth file | ``data.on_bad_frame=error``: exit 2, one line naming the frame and file, metrics ``failed``, the trajectory so far kept; ``skip``: the frame is left out, the run finishes |
| all-zero depth, black frame | the frame gets no pose (``frames_lost``), tracking goes on from the next frame |
| a frame repeated 10 times | tracked (a frozen camera), the run finishes with a bounded ATE |
| a time stamp going backwards | the frame is skipped (``frames_skipped``), the run finishes |
| a 1-second gap | the run finishes; frames after the gap are tracked or, if their pose fails the check, relocalised |
| kill -9 at random instants, then ``--resume`` | the finished files equal those of a run never stopped |
| the output folder cannot take more bytes | exit 1 with the error, no half-written file, the last checkpoint resumable |
"""
from __future__ import annotations

import json
import os
import random
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dgslam.eval import read_trajectory
from dgslam.gaussians.ply import read_ply
from dgslam.slam.checkpoint import CheckpointError
from dgslam.slam.run import load_run_config, run_from_config

import tiny_runs
from tiny_runs import CONFIG

ROOT = Path(__file__).resolve().parents[1]
FRAMES = 60
TINY = tiny_runs.TINY + ["output.keyframe_images=2"]


@pytest.fixture(scope="module")
def sequence_dir(tmp_path_factory):
    """A 60-frame 160x120 synthetic sequence as a TUM-layout folder of its own (the tests damage copies of it)."""
    return tiny_runs.make_sequence_folder(tmp_path_factory.mktemp("faults"), FRAMES)


def _overrides(folder: Path, *extra: str) -> list[str]:
    return tiny_runs.tum_overrides(folder, TINY, *extra)


def _run(folder: Path, out: Path, *extra: str) -> dict:
    cfg = load_run_config(CONFIG, _overrides(folder, *extra), out=str(out))
    return run_from_config(cfg, progress=False)


def _cli(folder: Path, out: Path, *extra: str, resume: bool = False, popen: bool = False, preexec=None):
    cmd = [sys.executable, "scripts/run_slam.py", CONFIG, *_overrides(folder, *extra), "--out", str(out), "--no-progress"]
    if resume:
        cmd.append("--resume")
    kw = dict(cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=preexec)
    if popen:
        return subprocess.Popen(cmd, **kw)
    return subprocess.run(cmd, timeout=900, **kw)


def _poses(out: Path) -> int:
    return len(read_trajectory(out / "traj_est.txt"))


def _copy(folder: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "seq"
    shutil.copytree(folder, dst)
    return dst


@pytest.fixture(scope="module")
def clean(sequence_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("clean") / "run"
    m = _run(sequence_dir, out)
    assert m["status"] == "done" and m["frames"] == FRAMES and m["frames_lost"] == 0
    return out, m


def _frame_file(folder: Path, kind: str, index: int) -> Path:
    lines = [ln for ln in (folder / f"{kind}.txt").read_text().splitlines() if ln and not ln.startswith("#")]
    return folder / lines[index].split()[1]


# ---------------------------------------------------------------------------------------------------- bad files
@pytest.mark.slow
@pytest.mark.parametrize("damage", ["truncated_rgb", "zero_byte_depth", "missing_depth"])
def test_bad_file_stops_with_one_line_naming_it_or_is_skipped(sequence_dir, tmp_path, damage):
    folder = _copy(sequence_dir, tmp_path)
    kind = "rgb" if damage.endswith("rgb") else "depth"
    path = _frame_file(folder, kind, 20)
    out = tmp_path / "error"
    if damage == "truncated_rgb":
        path.write_bytes(path.read_bytes()[:200])
    elif damage == "zero_byte_depth":
        path.write_bytes(b"")
    if damage == "missing_depth":  # deleted while the run goes on (a missing file at the start is refused at once)
        proc = _cli(folder, out, popen=True)
        t_end = time.time() + 600
        while time.time() < t_end and proc.poll() is None:
            try:
                if (json.loads((out / "metrics.json").read_text()).get("frames") or 0) >= 4:
                    break
            except (OSError, ValueError):
                pass
            time.sleep(0.05)
        path.unlink()
        stdout, stderr = proc.communicate(timeout=600)
        p = subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr)
    else:
        p = _cli(folder, out)
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr
    err = [ln for ln in p.stderr.splitlines() if ln.startswith("error:")]
    assert len(err) == 1 and "frame 20" in err[0] and path.name in err[0], p.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "failed" and path.name in m["error"]
    assert _poses(out) == 20  # the frames before it, kept
    m = _run(folder, tmp_path / "skip", "data.on_bad_frame=skip")
    assert m["status"] == "done" and m["frames"] == FRAMES - 1
    if damage == "missing_depth":  # and missing from the start: refused before the run, naming the file
        p = _cli(folder, tmp_path / "start")
        assert p.returncode == 2 and "Traceback" not in p.stderr and path.name in p.stderr, p.stderr


# ---------------------------------------------------------------------------------------------------- bad frames
@pytest.mark.slow
@pytest.mark.parametrize("fault", ["zero_depth:20", "black:20"])
def test_unusable_frame_gets_no_pose_and_tracking_goes_on(sequence_dir, clean, tmp_path, fault):
    out = tmp_path / "run"
    m = _run(sequence_dir, out, f"data.faults=[{fault}]")
    assert m["status"] == "done"
    assert m["frames_lost"] == 1 and m["losses"] == [[20, 20]] and m["relocalisations"] == 0
    assert m["frames"] == FRAMES - 1 == _poses(out)
    ts = read_trajectory(out / "traj_est.txt").timestamps
    lost_t = read_trajectory(clean[0] / "traj_est.txt").timestamps[20]
    assert abs(ts - lost_t).min() > 1e-3  # the lost frame has no line
    assert m["ate_rmse_m"] < 2.0 * clean[1]["ate_rmse_m"] + 0.01


@pytest.mark.slow
def test_frozen_frames_and_a_clock_jump(sequence_dir, clean, tmp_path):
    m = _run(sequence_dir, tmp_path / "repeat", "data.faults=[repeat:20:10]")
    assert m["status"] == "done" and m["frames"] + m["frames_lost"] == FRAMES
    assert m["ate_rmse_m"] < 3.0 * clean[1]["ate_rmse_m"] + 0.02
    m = _run(sequence_dir, tmp_path / "back", "data.faults=[time_back:20]")
    assert m["status"] == "done" and m["frames_skipped"] == 1 and m["frames"] == FRAMES - 1
    t = read_trajectory(tmp_path / "back" / "traj_est.txt").timestamps
    assert (t[1:] > t[:-1]).all()


@pytest.mark.slow
def test_one_second_gap(sequence_dir, clean, tmp_path):
    out = tmp_path / "gap"
    m = _run(sequence_dir, out, "data.faults=[drop:20-49]")  # 30 frames at 30 Hz
    assert m["status"] == "done"
    assert m["frames"] + m["frames_lost"] == FRAMES - 30 == m["frames"] + sum(b - a + 1 for a, b in m["losses"])
    assert m["frames"] >= 20 + 5  # tracking is back after the gap
    if m["pose_check_failures"]:
        assert m["relocalisations"] >= 1
    assert m["ate_rmse_m"] < 3.0 * clean[1]["ate_rmse_m"] + 0.02
    assert "Traceback" not in (out / "log.txt").read_text()


# ---------------------------------------------------------------------------------------------------- kill, resume
def _wait_for(path: Path, proc, timeout: float = 600) -> bool:
    t_end = time.time() + timeout
    while time.time() < t_end:
        if path.is_file():
            return True
        if proc.poll() is not None:
            return False
        time.sleep(0.05)
    return False


@pytest.mark.slow
def test_kill_at_random_instants_then_resume_equals_an_uninterrupted_run(sequence_dir, tmp_path):
    seed = int(os.environ.get("DGSLAM_KILL_SEED", time.time_ns() % 1_000_000))
    rng = random.Random(seed)
    ref = tmp_path / "ref"
    t0 = time.perf_counter()
    p = _cli(sequence_dir, ref)
    ref_s = time.perf_counter() - t0
    assert p.returncode == 0, p.stderr
    assert not (ref / "checkpoint").exists()  # removed once the run is done
    out = tmp_path / "killed"
    kills = 0
    # three kills (each run resumed from the last checkpoint), the second resume in the sequential order. A kill counts
    # only where it left a checkpoint to resume from: one that lands after the run has finished and removed its
    # checkpoint (while the process exits) interrupted nothing, so the first run is then started again, killed sooner.
    attempt, restarts = 0, 0
    while attempt < 3:
        mode = ["slam.pipelined=false"] if attempt == 2 else []
        proc = _cli(sequence_dir, out, *mode, resume=attempt > 0, popen=True)
        state = out / "checkpoint" / "state.pkl"
        if attempt == 0 and not _wait_for(state, proc):
            pytest.fail(f"no checkpoint appeared: {proc.communicate()}")
        time.sleep(rng.uniform(0.0, 0.5 * ref_s) / 2 ** restarts)
        if proc.poll() is None:
            proc.kill()
        proc.communicate()
        if not state.is_file():  # it had finished: nothing to resume
            if attempt == 0 and restarts < 3:
                restarts += 1
                shutil.rmtree(out)
                continue
            break
        kills += 1
        attempt += 1
    assert kills >= 1, f"seed {seed}: every run finished before its kill"
    if (out / "checkpoint" / "state.pkl").is_file():
        p = _cli(sequence_dir, out, resume=True)
        assert p.returncode == 0, f"seed {seed}: {p.stderr}"
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "done" and m.get("resumes", 0) >= 1, m
    assert (ref / "traj_est.txt").read_bytes() == (out / "traj_est.txt").read_bytes(), f"seed {seed}"
    a, b = read_ply(ref / "map.ply"), read_ply(out / "map.ply")
    assert a.keys() == b.keys()
    for k in a:
        assert (a[k] == b[k]).all(), f"seed {seed}: {k}"
    mr = json.loads((ref / "metrics.json").read_text())
    for k in ("frames", "keyframes", "num_gaussians", "ate_rmse_m", "psnr", "mapping"):
        assert mr[k] == m[k], (seed, k)


@pytest.mark.slow
def test_resume_refuses_another_config_and_needs_a_checkpoint(sequence_dir, tmp_path):
    out = tmp_path / "run"
    proc = _cli(sequence_dir, out, popen=True)
    assert _wait_for(out / "checkpoint" / "state.pkl", proc)
    proc.kill()
    proc.communicate()
    cfg = load_run_config(CONFIG, _overrides(sequence_dir, "mapping.iters=7", "seed=3"), out=str(out))
    with pytest.raises(CheckpointError) as e:
        run_from_config(cfg, progress=False, resume=True)
    assert "mapping.iters: 6 -> 7" in str(e.value) and "seed: 0 -> 3" in str(e.value) and str(out) in str(e.value)
    empty = tmp_path / "empty"
    p = _cli(sequence_dir, empty, resume=True)
    assert p.returncode == 2 and "no checkpoint to resume from" in p.stderr and str(empty) in p.stderr
    assert "Traceback" not in p.stderr


@pytest.mark.slow
def test_ctrl_c_then_resume_equals_an_uninterrupted_run(sequence_dir, clean, tmp_path):
    import signal

    out = tmp_path / "run"
    proc = _cli(sequence_dir, out, "output.checkpoint_every=0", popen=True)  # only the interrupt writes one
    t_end = time.time() + 600
    while time.time() < t_end and proc.poll() is None:
        try:
            if (json.loads((out / "metrics.json").read_text()).get("frames") or 0) >= 12:
                break
        except (OSError, ValueError):
            pass
        time.sleep(0.1)
    assert proc.poll() is None, proc.communicate()
    os.kill(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130 and "--resume" in err, err
    assert (out / "checkpoint" / "state.pkl").is_file()
    p = _cli(sequence_dir, out, "output.checkpoint_every=0", resume=True)
    assert p.returncode == 0, p.stderr
    assert (clean[0] / "traj_est.txt").read_bytes() == (out / "traj_est.txt").read_bytes()


# ---------------------------------------------------------------------------------------------------- out of disk
@pytest.mark.slow
def test_output_folder_full_fails_cleanly(sequence_dir, tmp_path):
    """Files beyond 100 kB cannot be written (RLIMIT_FSIZE: the kernel refuses the bytes, EFBIG): the first large
    write (a checkpoint blob, the map) fails; the run stops with one error line and leaves no half-written file."""
    limit = 100_000

    def small_files():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    out = tmp_path / "run"
    p = _cli(sequence_dir, out, preexec=small_files)
    assert p.returncode == 1, p.stderr
    assert "Traceback" not in p.stderr and "error:" in p.stderr
    left = [f for f in out.rglob("*") if f.is_file()]
    assert not [f for f in left if f.name.endswith(".tmp")], left
    for f in left:
        assert f.stat().st_size <= limit
        if f.suffix == ".ply":
            read_ply(f)
        if f.suffix == ".json":
            json.loads(f.read_text())
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "failed" and ("too large" in m["error"].lower() or "space" in m["error"].lower()), m


# ---------------------------------------------------------------------------------------------------- long runs
@pytest.mark.slow
def test_keyframe_images_beyond_the_budget_go_to_disk_with_the_same_result(sequence_dir, clean, tmp_path):
    """mapping.keyframes_in_memory bounds the keyframe images in memory (raised to the 5 one mapping step touches);
    the rest are on disk while the run goes on and read back when needed: the same files as all in memory."""
    out = tmp_path / "spill"
    m = _run(sequence_dir, out, "mapping.keyframes_in_memory=1")
    assert m["keyframes"] > 5, "too few keyframes to spill"
    assert m["mapping"]["keyframes_resident"] <= 5 and m["mapping"]["keyframe_loads"] > 0
    assert clean[1]["mapping"]["keyframes_resident"] == clean[1]["keyframes"]
    assert (clean[0] / "traj_est.txt").read_bytes() == (out / "traj_est.txt").read_bytes()
    a, b = read_ply(clean[0] / "map.ply"), read_ply(out / "map.ply")
    for k in a:
        assert (a[k] == b[k]).all(), k
    assert not (out / "spill").exists()  # removed at the end
