"""Kill -9 and --resume, over and over, on real frames: the run ends with the files of a run never stopped.

The chain (each step a ``scripts/run_slam.py`` process, dgslam/cli/resume_check.py):

1. a first run; while it runs, a ``--resume`` on the same folder (what ``run() { python ...; }; run & kill -9 $!``
   leaves: the shell killed, its Python child still writing) is refused with exit 2 and one line naming the holder,
   and leaves the folder as it was; then the first run is killed from outside;
2. a resume that kills itself inside ``checkpoint.write`` with ``state.pkl`` half written, after committing two;
3. a resume that kills itself inside ``checkpoint.write`` after the rename, before the old blobs are collected;
4. a resume in the sequential order killed from outside after two more checkpoints (a kill during a resumed run);
5. a resume to the end.

``traj_est.txt``, ``map.ply`` and ``traj_keyframes.txt`` are then byte-identical to the uninterrupted run's. Before
the run-folder lock (dgslam/slam/runlock.py) step 1's second process ran beside the first, and their commits
collected each other's blobs: the chain stopped with ``checkpoint blob ... is missing`` a few keyframes later.

On the shared real frames (fr1/rpy head100, 80 frames) when ``../shared`` is there, else on the tests' synthetic
160 x 120 clip.
"""
from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dgslam.cli import resume_check as rc
from dgslam.slam import runlock

import tiny_runs

ROOT = Path(__file__).resolve().parents[1]
HEAD100 = ROOT.parent / "shared" / "data" / "tum_fr1_rpy_head100"
# every keyframe commits a checkpoint; the map is optimised briefly and the real frames are read at 160 x 120 (what is
# checked is equality, not accuracy)
FAST = ["output.checkpoint_every=1", "output.mesh=false", "output.keyframe_images=2", "mapping.iters=6",
        "mapping.min_iters=2", "mapping.first_iters=20"]


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    """(config, overrides) of the sequence the chain runs on."""
    if HEAD100.is_dir():
        return "configs/tum/tum.yaml", [f"data.root={HEAD100.parent}", f"data.sequence={HEAD100.name}",
                                        "data.camera=fr1", "masks.semantic.provider=none", "data.end=80", *FAST,
                                        "data.resize=[160,120]", "mapping.downscale=1", "tracking.downscale=1"]
    folder = tiny_runs.make_sequence_folder(tmp_path_factory.mktemp("resume"), 60)
    return tiny_runs.CONFIG, tiny_runs.tum_overrides(folder, tiny_runs.TINY, *FAST)


@pytest.mark.slow
def test_kill_and_resume_chain_equals_an_uninterrupted_run(source, tmp_path):
    config, ov = source
    ref = tmp_path / "ref"
    r = rc.launch(config, ov, ref, resume=False, fate=rc.Fate("finish"))
    assert r.returncode == 0, r.stderr
    out = tmp_path / "killed"

    # 1. a first run; a second process on its folder is refused while it lives; then kill -9
    first = subprocess.Popen(rc.run_command(config, ov, out, resume=False), cwd=ROOT, stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE, text=True)
    try:
        t_end = time.time() + 600
        while rc.committed(out) is None and first.poll() is None and time.time() < t_end:
            time.sleep(0.02)
        assert first.poll() is None, first.communicate()[1]
        second = subprocess.run(rc.run_command(config, ov, out, resume=True), cwd=ROOT, capture_output=True,
                                text=True, timeout=600)
        assert second.returncode == 2, second.stderr
        lines = second.stderr.strip().splitlines()
        assert len(lines) == 1 and "in use by another dgslam process" in lines[0], second.stderr
        assert f"pid {first.pid}" in lines[0] and str(out) in lines[0] and "Traceback" not in second.stderr
        assert first.poll() is None  # the first run goes on (what it commits is resumed from below)
    finally:
        first.kill()
        first.wait()
    assert rc.committed(out) is not None

    # 2-5: kills inside the commit (torn state, uncollected blobs), a kill from outside during a resumed run, the end
    fates = [rc.Fate("torn", commits=3), rc.Fate("uncollected", commits=3),
             rc.Fate("outside", commits=2, sequential=True), rc.Fate("finish")]
    for fate in fates:
        r = rc.launch(config, ov, out, resume=True, fate=fate)
        if fate.how == "finish":
            assert r.returncode == 0, r.stderr
            continue
        assert r.killed, f"{fate}: the run ended before its kill (rc {r.returncode}): {r.stderr[-2000:]}"
        assert r.commits_seen >= 2, f"{fate}: {r.commits_seen} checkpoints committed after the resume"
        assert "error" not in r.stderr, r.stderr
    same = rc.same_outputs(ref, out)
    assert same == {"traj": True, "map": True, "keyframes": True, "status": "done", "resumes": 4}, same
    mr, mo = (json.loads((d / "metrics.json").read_text()) for d in (ref, out))
    for k in ("frames", "keyframes", "num_gaussians", "ate_rmse_m", "psnr"):
        assert mr[k] == mo[k], k
    assert not (out / "checkpoint").exists()


def test_the_lock_refuses_a_second_holder_and_is_freed_by_death(tmp_path):
    """In this process: a second lock on the folder fails naming the holder; a child that takes the lock and is
    killed with SIGKILL frees it (the kernel drops a dead process's flock)."""
    with runlock.RunFolderLock(tmp_path) as lock:
        assert lock.held
        with pytest.raises(runlock.RunFolderBusy) as e:
            runlock.RunFolderLock(tmp_path).acquire()
        assert str(tmp_path) in str(e.value) and "in use" in str(e.value)
    runlock.RunFolderLock(tmp_path).acquire().release()  # released: free again
    code = (f"import sys, time; sys.path.insert(0, {str(ROOT)!r}); from dgslam.slam.runlock import RunFolderLock; "
            f"RunFolderLock({str(tmp_path)!r}).acquire(); print('held', flush=True); time.sleep(60)")
    child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "held"
        with pytest.raises(runlock.RunFolderBusy) as e:
            runlock.RunFolderLock(tmp_path).acquire()
        assert f"pid {child.pid}" in str(e.value)
    finally:
        child.kill()
        child.wait()
    runlock.RunFolderLock(tmp_path).acquire().release()
