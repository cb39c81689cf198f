"""The tools around a run (issue 15): the run report, the ``dgslam`` command, sweeps on Ray, the browser viewer.

Every check runs the real thing on a tiny synthetic sequence (16 frames, 160x120, as a TUM-layout folder): a report
whose ATE label is the one of ``metrics.json``; each console command's ``--help`` and a real call; a 2 x 2 sweep
through a local Ray with its table checked against a separate ``run_slam.py`` run, a failed task reported with its
error, a half-finished sweep resumed; the live viewer and the run-folder viewer opened in headless Chromium.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import yaml

from dgslam.data import load_sequence
from dgslam.eval import ate, read_trajectory
from dgslam.slam.run import load_run_config, run_from_config

import tiny_runs
from tiny_runs import CONFIG

ROOT = Path(__file__).resolve().parents[1]
FRAMES = 16
SWEEP_FRAMES = 10  # frames per sweep run (6 runs through Ray, 2 again on resume, 1 separate)
ARTIFACTS = ROOT / "output" / "test-artifacts"
TINY = tiny_runs.TINY + ["output.keyframe_images=3"]


@pytest.fixture(scope="module")
def seq_dir(tmp_path_factory):
    return tiny_runs.make_sequence_folder(tmp_path_factory.mktemp("tools"), FRAMES)


def _ov(folder: Path, *extra: str) -> list[str]:
    return tiny_runs.tum_overrides(folder, TINY, *extra)


@pytest.fixture(scope="module")
def run_dir(seq_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "run"
    m = run_from_config(load_run_config(CONFIG, _ov(seq_dir), out=str(out)), progress=False)
    assert m["status"] == "done"
    return out


def _dgslam() -> list[str]:
    exe = Path(sys.executable).parent / "dgslam"
    return [str(exe)] if exe.is_file() else [sys.executable, "-m", "dgslam.cli"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ---------------------------------------------------------------------------------------------------- report
def test_report_is_written_and_its_ate_label_is_the_metrics_one(run_dir):
    from PIL import Image

    from dgslam.eval.report import ate_label, write_report

    m = json.loads((run_dir / "metrics.json").read_text())
    assert (run_dir / "report.png").is_file() and (run_dir / "report.html").is_file()  # written by the run itself
    rep = write_report(run_dir)
    assert rep.labels["ate"] == ate_label(m["ate_rmse_m"]) == f"ATE RMSE {m['ate_rmse_m'] * 100:.2f} cm"
    # the plotted errors are the scored ones: recomputed from the folder's files by the same evaluator
    assert rep.ate_rmse_m == pytest.approx(m["ate_rmse_m"], rel=1e-9)
    ref = ate(read_trajectory(run_dir / "traj_gt.txt"), read_trajectory(run_dir / "traj_est.txt"), align="se3")
    assert ref.stats["rmse"] == pytest.approx(m["ate_rmse_m"], rel=1e-9)
    assert rep.labels["ate"] in (run_dir / "report.html").read_text()
    img = np.asarray(Image.open(rep.png).convert("L"), np.float32)
    assert img.shape[0] > 800 and img.shape[1] > 1000 and img.std() > 20  # a picture, not a blank page
    for p in (run_dir / "report.html").read_text().split('href="')[1:]:
        assert (run_dir / p.split('"')[0]).is_file()  # every link resolves


def test_report_without_ground_truth(run_dir, tmp_path):
    from dgslam.eval.report import write_report

    d = tmp_path / "r"
    shutil.copytree(run_dir, d)
    (d / "traj_gt.txt").unlink()
    m = json.loads((d / "metrics.json").read_text())
    m.pop("ate_rmse_m")
    (d / "metrics.json").write_text(json.dumps(m))
    rep = write_report(d)
    assert rep.ate_rmse_m is None and rep.labels["ate"] == "ATE: no ground truth"


# ---------------------------------------------------------------------------------------------------- commands
@pytest.mark.parametrize("cmd", [[], ["run"], ["eval"], ["eval", "ate"], ["view"], ["sweep"], ["synth"]])
def test_every_command_answers_help(cmd):
    r = subprocess.run(_dgslam() + cmd + ["--help"], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert "usage" in r.stdout.lower()


def test_commands_do_their_job(run_dir, tmp_path):
    # eval: the same ATE as the run's metrics
    r = subprocess.run(_dgslam() + ["eval", "ate", str(run_dir / "traj_gt.txt"), str(run_dir / "traj_est.txt"),
                                    "--json", str(tmp_path / "ate.json")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    m = json.loads((run_dir / "metrics.json").read_text())
    assert json.loads((tmp_path / "ate.json").read_text())["rmse"] == pytest.approx(m["ate_rmse_m"], rel=1e-9)
    # synth: a 3-frame sequence on disk, TUM layout
    r = subprocess.run(_dgslam() + ["synth", "static", "--out", str(tmp_path / "s"), "num_frames=3", "sensor.width=64",
                                    "sensor.height=48", "--workers", "1"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert len(load_sequence(load_run_config(CONFIG, ["data.dataset=tum", "data.root=/", "data.resize=null",
                                                      f"data.sequence={tmp_path / 's'}"]).data)) == 3
    # view: serves the folder, then stops by itself
    port = _free_port()
    p = subprocess.Popen(_dgslam() + ["view", str(run_dir), "--port", str(port), "--seconds", "60"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert _wait_http(port, 120), "dgslam view did not answer HTTP"
        line = ""
        while "viewer:" not in line and p.poll() is None:  # the folder is on the page
            line = p.stdout.readline()
        assert f"127.0.0.1:{port}" in line
    finally:
        p.send_signal(signal.SIGINT)
        p.wait(timeout=30)
    assert p.returncode == 0
    # an unknown command is refused with the list
    r = subprocess.run(_dgslam() + ["fly"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "unknown command" in r.stderr and "sweep" in r.stderr


def _wait_http(port: int, seconds: float) -> bool:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=2) as r:
                if r.status == 200:
                    return True
        except OSError:
            time.sleep(0.3)
    return False


# ---------------------------------------------------------------------------------------------------- sweeps
def _sweep_file(seq_dir: Path, tmp_path: Path, variants: dict) -> Path:
    second = tmp_path / "seq_b"
    if not second.exists():  # the second sequence: frames 4-13 of the same (a different run)
        shutil.copytree(seq_dir, second)
    spec = {"reference": "full", "frames": -1, "set": TINY, "resources": {"cpus": 1},
            "sequences": [{"config": str(ROOT / CONFIG), "name": "a", "frames": SWEEP_FRAMES,
                           "overrides": ["data.dataset=tum", "data.root=/", f"data.sequence={seq_dir}"]},
                          {"config": str(ROOT / CONFIG), "name": "b",
                           "overrides": ["data.dataset=tum", "data.root=/", f"data.sequence={second}", "data.start=4",
                                         f"data.end={4 + SWEEP_FRAMES}"]}],
            "variants": variants}
    p = tmp_path / "sweep.yaml"
    p.write_text(yaml.safe_dump(spec))
    return p


def test_sweep_on_local_ray_matches_separate_runs_and_resumes(seq_dir, tmp_path):
    pytest.importorskip("ray")
    variants = {"full": [], "no_masks": ["configs/ablation/no_masks.yaml"], "broken": ["mapping.no_such_key=1"]}
    sw = _sweep_file(seq_dir, tmp_path, variants)
    out = tmp_path / "out"
    r = subprocess.run(_dgslam() + ["sweep", str(sw), "--out", str(out), "--no-progress"], capture_output=True,
                       text=True, timeout=1500, cwd=ROOT)
    assert r.returncode == 1, r.stderr  # the broken variant fails, the others stand
    res = json.loads((out / "results.json").read_text())
    rows = {(x["variant"], x["sequence"]): x for x in res["rows"]}
    assert len(rows) == 6
    for s in ("a", "b"):
        for v in ("full", "no_masks"):
            row = rows[(v, s)]
            assert row["status"] == "done", row.get("error")
            assert (out / v / s / "metrics.json").is_file() and (out / v / s / "report.png").is_file()
        bad = rows[("broken", s)]
        assert bad["status"] == "failed" and "no_such_key" in bad["error"]
    md = (out / "results.md").read_text()
    assert "no_such_key" in md  # the failure is in the table with its error
    ratio = rows[("no_masks", "a")]["ate_rmse_m"] / rows[("full", "a")]["ate_rmse_m"]
    assert f"| no_masks | a | done |" in md and f"| {ratio:.2f} |" in md
    # a separate run_slam.py run of one cell (same thread count) gives the same trajectory and ATE
    sep = tmp_path / "separate"
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    p = subprocess.run([sys.executable, "scripts/run_slam.py", CONFIG, *_ov(seq_dir, f"data.end={SWEEP_FRAMES}"), "--ablation",
                        "configs/ablation/no_masks.yaml", "--out", str(sep), "--no-progress"], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr
    m = json.loads((sep / "metrics.json").read_text())
    assert m["ate_rmse_m"] == pytest.approx(rows[("no_masks", "a")]["ate_rmse_m"], rel=1e-9)
    assert (sep / "traj_est.txt").read_bytes() == (out / "no_masks" / "a" / "traj_est.txt").read_bytes()

    # resume a half-finished sweep: one run folder lost, one left "running" (a crash); only those two run again
    shutil.rmtree(out / "full" / "b")
    mp = out / "no_masks" / "a" / "metrics.json"
    mm = json.loads(mp.read_text())
    mm["status"] = "running"
    mp.write_text(json.dumps(mm))
    before = (out / "full" / "a" / "metrics.json").stat().st_mtime_ns
    sw2 = _sweep_file(seq_dir, tmp_path, {k: v for k, v in variants.items() if k != "broken"})
    r = subprocess.run(_dgslam() + ["sweep", str(sw2), "--out", str(out), "--no-progress"], capture_output=True,
                       text=True, timeout=1500, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    res = json.loads((out / "results.json").read_text())
    rows2 = {(x["variant"], x["sequence"]): x for x in res["rows"]}
    assert len(rows2) == 4 and all(x["status"] == "done" for x in rows2.values())
    assert rows2[("full", "a")].get("skipped") and rows2[("no_masks", "b")].get("skipped")
    assert not rows2[("full", "b")].get("skipped") and not rows2[("no_masks", "a")].get("skipped")
    assert (out / "full" / "a" / "metrics.json").stat().st_mtime_ns == before  # not run again
    assert rows2[("full", "b")]["ate_rmse_m"] == pytest.approx(rows[("full", "b")]["ate_rmse_m"], rel=1e-9)


def test_sweep_file_mistakes_name_the_key(tmp_path):
    from dgslam.config import ConfigError
    from dgslam.sweep.spec import parse_sweep

    base = {"reference": "full", "sequences": [{"preset": "walking_xyz", "seed": 0}], "variants": {"full": []}}
    assert len(parse_sweep(base).tasks(tmp_path)) == 1
    for bad, needle in [({**base, "variant": {}}, "unknown keys ['variant']"),
                        ({**base, "reference": "x"}, "reference"),
                        ({**base, "sequences": [{"preset": "nope"}]}, "sequences[0]"),
                        ({**base, "variants": {"full": ["nothing"]}}, "variants.full"),
                        ({**base, "variants": {"full": ["missing.yaml"]}}, "no such ablation file")]:
        with pytest.raises(ConfigError, match=needle.replace("[", r"\[").replace("]", r"\]")):
            parse_sweep(bad)
    # a TUM folder that is not there is no mistake in the file: the sweep runs the others and reports it missing
    from dgslam.sweep.spec import missing_sequence

    gone = parse_sweep({**base, "sequences": [{"tum": str(tmp_path / "none"), "camera": "fr1"}, *base["sequences"]]})
    why = [missing_sequence(t) for t in gone.tasks(tmp_path)]
    assert why[0].startswith("missing: no sequence folder") and str(tmp_path / "none") in why[0] and why[1] is None
    sw = parse_sweep(yaml.safe_load((ROOT / "configs" / "sweeps" / "paper_ablation.yaml").read_text())
                     if (ROOT.parent / "shared" / "data" / "tum_fr1_rpy_head100").is_dir() else base,
                     ROOT / "configs" / "sweeps" / "paper_ablation.yaml")
    assert sw.reference == "full"


# ---------------------------------------------------------------------------------------------------- viewer
def _browser():
    """Headless Debian chromium driven by selenium (skip with the reason where either is missing)."""
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        pytest.skip("selenium is not installed (pip install -e .[test])")
    chrome = shutil.which("chromium") or shutil.which("chromium-browser")
    driver = shutil.which("chromedriver")
    if not chrome or not driver:
        pytest.skip("Debian's chromium and chromium-driver are not installed (.ci/run installs them: apt-get install "
                    "chromium chromium-driver)")
    opts = webdriver.ChromeOptions()
    opts.binary_location = chrome
    for a in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--window-size=1280,800",
              "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist"):
        opts.add_argument(a)
    return webdriver.Chrome(service=Service(executable_path=driver), options=opts)


def _page_shows(drv, url: str, keyframes: int, shot: Path, seconds: float = 90) -> str:
    """Open ``url``, wait until the panel reads ``keyframes: N`` and the 3-D canvas has drawn, screenshot it."""
    from PIL import Image

    drv.get(url)
    end = time.monotonic() + seconds
    text = ""
    while time.monotonic() < end:
        text = drv.execute_script("return document.body.innerText || ''")
        if f"keyframes: {keyframes}" in text and drv.execute_script("return document.querySelectorAll('canvas').length"):
            break
        time.sleep(0.5)
    time.sleep(3.0)  # the splats and frustums arrive over the websocket, then draw
    shot.parent.mkdir(parents=True, exist_ok=True)
    drv.save_screenshot(str(shot))
    img = np.asarray(Image.open(shot).convert("RGB"), np.float32)
    assert f"keyframes: {keyframes}" in text, f"the page never read 'keyframes: {keyframes}': {text[:500]!r}"
    assert img.std() > 10 and len(np.unique(img.reshape(-1, 3)[::97], axis=0)) > 50, "blank screenshot"
    return text


@pytest.mark.slow
def test_live_viewer_and_run_folder_viewer_in_headless_chromium(seq_dir, tmp_path):
    drv = _browser()
    try:
        port = _free_port()
        out = tmp_path / "live"
        p = subprocess.Popen([sys.executable, "scripts/run_slam.py", CONFIG, *_ov(seq_dir), "--out", str(out),
                              "--no-progress", "--viewer", str(port), "--viewer-wait", "600"],
                             cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            answered_while_running = False
            end = time.monotonic() + 600
            status = None
            while time.monotonic() < end and p.poll() is None:
                mp = out / "metrics.json"
                status = json.loads(mp.read_text()).get("status") if mp.is_file() else None
                if status == "done":
                    break
                if status == "running" and not answered_while_running:
                    answered_while_running = _wait_http(port, 1)
                time.sleep(0.3)
            assert status == "done", p.stderr.read() if p.poll() is not None else "the run did not finish"
            assert answered_while_running, "the page did not answer HTTP while the run went on"
            m = json.loads((out / "metrics.json").read_text())
            _page_shows(drv, f"http://127.0.0.1:{port}", m["keyframes"], ARTIFACTS / "viewer_live.png")
        finally:
            p.send_signal(signal.SIGINT)
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
        from dgslam.cli.view import RunView

        view = RunView(out, port=0)
        try:
            text = _page_shows(drv, view.url, m["keyframes"], ARTIFACTS / "viewer_run_folder.png")
            assert "keyframe" in text and len(view.images) >= 2
            view.slider.value = len(view.images) - 1  # the slider moves the red frustum to another keyframe
        finally:
            view.close()
    finally:
        drv.quit()


def test_splat_covariances_are_the_maps_gaussians():
    """The viewer's covariances are R diag(s^2) R^T of the map's rotation (the project's quaternion convention, xyzw)
    and scales; colours the DC term's; opacities as they are; ``max_count`` keeps the most opaque."""
    import torch

    from dgslam.geometry.se3 import quat_to_rotmat
    from dgslam.viz.viewer import gaussians_for_viser

    rng = np.random.default_rng(0)
    n = 50
    q = rng.standard_normal((n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    s = rng.uniform(0.01, 0.2, (n, 3))
    op = rng.uniform(0, 1, n)
    dc = rng.standard_normal((n, 3))
    out = gaussians_for_viser(rng.standard_normal((n, 3)), s, q, op, dc)
    R = quat_to_rotmat(torch.from_numpy(q)).numpy()
    for i in range(0, n, 7):
        ref = R[i] @ np.diag(s[i] ** 2) @ R[i].T
        assert np.allclose(out["covariances"][i], ref, atol=1e-6)
        # a sample direction: the variance along R's first axis is s_x^2
        assert float(R[i][:, 0] @ out["covariances"][i] @ R[i][:, 0]) == pytest.approx(s[i, 0] ** 2, rel=1e-4)
    assert np.allclose(out["rgbs"], np.clip(0.5 + 0.28209479177387814 * dc, 0, 1), atol=1e-6)
    assert np.allclose(out["opacities"][:, 0], op, atol=1e-6)
    top = gaussians_for_viser(rng.standard_normal((n, 3)), s, q, op, dc, max_count=10)
    assert len(top["centers"]) == 10 and top["opacities"].min() >= np.sort(op)[-10] - 1e-6


def test_live_viewer_ate_so_far_is_the_evaluators_se3_ate():
    """The live page's "ATE so far" goes through the evaluator: a rigidly moved copy of the ground truth scores 0, a
    known per-pose offset perpendicular to a straight path scores its RMS; unmatched stamps are left out."""
    from types import SimpleNamespace

    from dgslam.eval.trajectory import Trajectory
    from dgslam.viz.live import LiveViewer

    n = 40
    t = np.arange(n) * 0.1
    P = np.tile(np.eye(4), (n, 1, 1))
    P[:, 0, 3] = np.linspace(0, 2, n)
    gt = Trajectory(t, P)
    host = SimpleNamespace(gt=gt, max_dt=0.02)
    c, s_ = np.cos(0.7), np.sin(0.7)
    R = np.array([[c, -s_, 0], [s_, c, 0], [0, 0, 1]])
    moved = P[:, :3, 3] @ R.T + [0.3, -1.0, 2.0]
    assert LiveViewer._ate_so_far(host, t, moved) == pytest.approx(0.0, abs=1e-9)
    # +-1 cm along z in the pattern + - - +: zero mean and uncorrelated with the path, so the best alignment leaves
    # it in place and the RMSE is exactly 1 cm
    off = P[:, :3, 3].copy()
    off[:, 2] += 0.01 * np.resize([1, -1, -1, 1], n)
    assert LiveViewer._ate_so_far(host, t, off) == pytest.approx(0.01, rel=1e-6)
    # stamps 0.05 s away from every ground-truth pose match nothing: no score yet
    assert LiveViewer._ate_so_far(host, t + 0.05, moved) is None
    assert LiveViewer._ate_so_far(SimpleNamespace(gt=None, max_dt=0.02), t, moved) is None
