"""scripts/eval.py: --help, the ate/rpe table, JSON keys, plots, clear errors."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import torch

from dgslam.eval import Trajectory, write_trajectory
from dgslam.eval.config import EvalConfig
from dgslam.eval.evaluate import evaluate_trajectory
from dgslam.geometry import se3

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "eval.py"


def _run(*args):
    return subprocess.run([sys.executable, str(SCRIPT), *map(str, args)], capture_output=True, text=True)


def _script():
    """scripts/eval.py imported in-process (a subprocess per call costs seconds)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("dgslam_eval_script", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _pair(tmp_path):
    rng = np.random.default_rng(0)
    t = 50.0 + np.arange(90) / 30.0
    P = se3.se3_exp(torch.as_tensor(np.cumsum(rng.normal(0, 0.02, (90, 6)), 0))).numpy()
    Pe = se3.se3_exp(torch.as_tensor(rng.normal(0, 0.01, (90, 6)))).numpy() @ P
    write_trajectory(tmp_path / "gt.txt", Trajectory(t, P))
    write_trajectory(tmp_path / "est.txt", Trajectory(t + 0.002, Pe))
    return Trajectory(t, P), Trajectory(t + 0.002, Pe)


def test_help(capsys):
    import pytest

    r = _run("--help")
    assert r.returncode == 0 and "usage" in r.stdout and "ate" in r.stdout
    mod = _script()
    for sub in (["ate"], ["rpe"]):
        with pytest.raises(SystemExit) as e:
            mod.main([*sub, "--help"])
        assert e.value.code == 0 and "usage" in capsys.readouterr().out


def test_ate_table_json_plots(tmp_path):
    _pair(tmp_path)
    r = _run("ate", tmp_path / "gt.txt", tmp_path / "est.txt", "--align", "sim3", "--json", tmp_path / "o" / "ate.json", "--plot", tmp_path / "o")
    assert r.returncode == 0, r.stderr
    assert "rmse" in r.stdout and "median" in r.stdout and "align=sim3" in r.stdout
    out = json.loads((tmp_path / "o" / "ate.json").read_text())
    assert {"rmse", "mean", "median", "std", "min", "max", "n"} <= set(out) and out["n"] == 90
    assert out["min"] <= out["median"] <= out["max"] and out["mean"] <= out["rmse"]
    for png in ("ate_trajectory.png", "ate_error.png"):
        assert (tmp_path / "o" / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_rpe_time_delta_and_errors(tmp_path, capsys):
    _pair(tmp_path)
    mod = _script()
    args = ["rpe", tmp_path / "gt.txt", tmp_path / "est.txt", "--delta-s", "0.5", "--json", tmp_path / "r.json", "--plot", tmp_path]
    assert mod.main([str(a) for a in args]) == 0
    assert "rotation [deg]" in capsys.readouterr().out
    out = json.loads((tmp_path / "r.json").read_text())
    assert out["delta_unit"] == "seconds" and out["translation"]["n"] == 90 - 15
    assert (tmp_path / "rpe_error.png").is_file()
    (tmp_path / "bad.txt").write_text("1 2 3\n")
    assert mod.main(["ate", str(tmp_path / "gt.txt"), str(tmp_path / "bad.txt")]) == 2
    err = capsys.readouterr().err
    assert "bad.txt:1" in err and "Traceback" not in err


def test_evaluate_trajectory_reads_eval_config(tmp_path):
    gt, est = _pair(tmp_path)
    res = evaluate_trajectory(gt, est, EvalConfig(rpe_delta=3, rpe_all_pairs=False), out_dir=tmp_path / "run")
    assert res["ate"]["align"] == "se3" and res["rpe"]["delta"] == 3 and not res["rpe"]["all_pairs"]
    saved = json.loads((tmp_path / "run" / "trajectory_metrics.json").read_text())
    assert saved["ate"]["rmse"] == res["ate"]["rmse"]
    assert (tmp_path / "run" / "ate_trajectory.png").is_file() and (tmp_path / "run" / "rpe_error.png").is_file()
