"""slam.pipelined: mapping in a worker thread gives exactly the sequential result; a failure inside mapping stops the
run with the worker's error, keeps the partial outputs and never hangs; the worker itself runs tasks in order."""
from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import pytest
import torch

from dgslam.gaussians.ply import read_ply
from dgslam.mapping.mapper import Mapper
from dgslam.slam.run import load_run_config, run_from_config
from dgslam.slam.worker import MappingWorker, MappingWorkerError
from dgslam.utils.threads import thread_plan

import tiny_runs

SHORT = [*tiny_runs.TINY, "data.synthetic_frames=24", "data.synthetic_overrides=[sensor.width=160, sensor.height=120]",
         "frontend.filter_thresh=3.0"]  # 4+ keyframes in 24 frames (the camera's flow only: frontend.filter_static)


def _cfg(base: Path, name: str, *extra: str):
    ov = SHORT + [f"data.cache_dir={base / 'synthetic_cache'}", *extra]
    return load_run_config("configs/synthetic_slam/walking_xyz.yaml", ov, out=str(base / name))


def _mapping_threads() -> set[threading.Thread]:
    """Live mapping worker threads (other tests' unfinished DGSLAM objects may hold some: compare sets)."""
    return {t for t in threading.enumerate() if t.name == "dgslam-mapping"}


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    base = tmp_path_factory.mktemp("pipelined")
    before = _mapping_threads()
    # sequential with a one-thread trajectory filler against pipelined with two filler threads: both must change
    # nothing (a failure here: run the two halves apart, slam.refill_threads=1 on both sides)
    seq_cfg = _cfg(base, "seq", "slam.pipelined=false", "slam.refill_threads=1")
    pip_cfg = _cfg(base, "pip", "slam.pipelined=true", "slam.refill_threads=2")
    assert seq_cfg.frontend.refill
    m_seq = run_from_config(seq_cfg, progress=False)
    m_pip = run_from_config(pip_cfg, progress=False)
    m_pip["_left_threads"] = _mapping_threads() - before
    return base, m_seq, m_pip


@pytest.mark.slow
def test_pipelined_equals_sequential_bit_for_bit(pair):
    """Also: the trajectory filler with two threads equals the one-thread filler."""
    base, m_seq, m_pip = pair
    assert m_pip["threads"]["pipelined"] and not m_seq["threads"]["pipelined"]
    assert m_seq["keyframes"] >= 4  # enough keyframes that mapping overlaps the front end
    a, b = (base / "seq" / "traj_est.txt").read_bytes(), (base / "pip" / "traj_est.txt").read_bytes()
    assert a == b
    pa, pb = read_ply(base / "seq" / "map.ply"), read_ply(base / "pip" / "map.ply")
    assert pa.keys() == pb.keys()
    for k in pa:
        assert torch.equal(pa[k], pb[k]), k
    for key in ("num_gaussians", "keyframes", "ate_rmse_m", "psnr", "ssim"):
        assert m_seq[key] == m_pip[key], key
    assert m_seq["mapping"] == m_pip["mapping"]


@pytest.mark.slow
def test_pipelined_run_reports_fps_without_setup(pair):
    _, _, m = pair
    assert m["setup_s"] > 0 and m["fps"] > 0
    assert m["setup"]["kernel"] in ("installed", "jit", "none")
    # fps counts the loop and the final stage only
    assert m["fps"] == pytest.approx(m["frames"] / m["loop_s"])
    assert m["timing_s"]["mapping_wait"] <= m["loop_s"]
    assert not m["_left_threads"]  # the worker is gone after the run


@pytest.mark.slow
@pytest.mark.parametrize("pipelined", [True, False])
def test_mapping_failure_stops_the_run_with_its_error(tmp_path, monkeypatch, pipelined):
    calls = {"n": 0}
    original = Mapper.map_keyframe

    def failing(self, kf):
        calls["n"] += 1
        if calls["n"] == 3:
            raise FloatingPointError("boom in mapping")
        return original(self, kf)

    monkeypatch.setattr(Mapper, "map_keyframe", failing)
    cfg = _cfg(tmp_path, "fail", f"slam.pipelined={str(pipelined).lower()}")
    before = _mapping_threads()
    t0 = time.perf_counter()
    with pytest.raises(MappingWorkerError, match="boom in mapping") as info:
        run_from_config(cfg, progress=False)
    assert isinstance(info.value.__cause__, FloatingPointError)
    assert time.perf_counter() - t0 < 300
    out = Path(cfg.output.dir)
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "failed" and "boom in mapping" in m["error"]
    lines = [ln for ln in (out / "traj_est.txt").read_text().splitlines() if ln and not ln.startswith("#")]
    assert 0 < len(lines) == m["frames"]
    assert (out / "map.ply").is_file()  # the map of the two keyframes mapped before the failure
    assert not _mapping_threads() - before


def test_worker_runs_tasks_in_submission_order():
    w = MappingWorker(pipelined=True, threads=1, name="test-order")
    seen = []
    for i in range(50):
        w.submit(lambda i=i: (time.sleep(0.001 * (i % 3)), seen.append(i)))
    w.wait()
    assert seen == list(range(50)) and w.idle
    w.close()
    assert not [t for t in threading.enumerate() if t.name == "test-order"]


def test_worker_error_is_raised_and_later_tasks_dropped():
    w = MappingWorker(pipelined=True)
    seen = []
    w.submit(seen.append, 1)
    w.submit(lambda: 1 / 0, name="divide")
    w.submit(seen.append, 3)
    with pytest.raises(MappingWorkerError, match="divide.*ZeroDivisionError"):
        w.wait()
    assert seen == [1]
    with pytest.raises(MappingWorkerError):
        w.submit(seen.append, 4)
    w.close()


def test_worker_sets_its_own_thread_count():
    main = torch.get_num_threads()
    w = MappingWorker(pipelined=True, threads=1)
    got = []
    w.submit(lambda: got.append(torch.get_num_threads()))
    w.wait()
    w.close()
    assert got == [1] and torch.get_num_threads() == main
    inline = MappingWorker(pipelined=False, threads=1)
    inline.submit(lambda: got.append(torch.get_num_threads()))
    assert got[-1] == 1 and torch.get_num_threads() == main  # restored after the inline task


def test_thread_plan():
    assert thread_plan(0, 0, cpus=2) == (1, 1)
    assert thread_plan(0, 0, cpus=1) == (1, 1)
    assert thread_plan(0, 0, cpus=16) == (8, 8)
    assert thread_plan(3, 0, cpus=16) == (3, 13)
    assert thread_plan(2, 5, cpus=2) == (2, 5)
    with pytest.raises(ValueError, match="slam.tracking_threads"):
        thread_plan(-1, 0)


def test_prefetch_keeps_order_and_raises_in_place():
    from dgslam.slam.prefetch import prefetch

    def items():
        for i in range(10):
            if i == 7:
                raise OSError("frame 7 unreadable")
            yield i

    got = []
    with pytest.raises(OSError, match="frame 7"):
        for x in prefetch(items(), 3):
            got.append(x)
    assert got == list(range(7))
    assert list(prefetch(iter(range(5)), 0)) == list(range(5))
    # stopping early stops the reader
    gen = prefetch(iter(range(100)), 2)
    assert next(gen) == 0
    gen.close()
    assert not [t for t in threading.enumerate() if t.name == "dgslam-reader"]
