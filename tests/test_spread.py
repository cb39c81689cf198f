"""scripts/bench_spread.py and dgslam/sweep/spread.py: the statistics on hand-made rows, the task grid's overrides,
the JSON rows and --resume with the runner mocked (no SLAM run)."""
import importlib.util
import json
from pathlib import Path

import pytest

import dgslam.sweep.runner as runner
from dgslam.config import ConfigError
from dgslam.sweep import spread
from dgslam.sweep.jobs import VARIANTS

ROOT = Path(__file__).resolve().parents[1]


def row(variant, start, ate, seed=0, sequence="synthetic/walking_xyz", status="done", **kw):
    return dict(variant=variant, sequence=sequence, start=start, seed=seed, ate_rmse_m=ate, status=status, **kw)


def test_summarize_by_hand():
    s = spread.summarize([1.0, 6.0, None, 2.0])
    assert s == pytest.approx({"n": 3, "mean": 3.0, "min": 1.0, "max": 6.0, "spread": 5.0, "rel_spread": 5.0 / 3.0})
    assert spread.summarize([None]) is None
    assert spread.summarize([0.0, 0.0])["rel_spread"] is None


def test_group_stats_by_hand():
    rows = [row("full", 0, 0.01, fps=2.0, rpe_trans_m_median=0.004), row("full", 10, 0.03, fps=4.0),
            row("full", 20, 0.02, fps=3.0, rpe_trans_m_median=0.002), row("full", 30, None, status="failed"),
            row("coarse_only", 0, 0.05), row("coarse_only", 10, 0.04), row("coarse_only", 20, 0.06)]
    full, coarse = spread.group_stats(rows)
    assert (full["sequence"], full["variant"], full["failed"]) == ("synthetic/walking_xyz", "full", 1)
    assert full["ate_cm"] == pytest.approx({"n": 3, "mean": 2.0, "min": 1.0, "max": 3.0, "spread": 2.0, "rel_spread": 1.0})
    assert full["fps_mean"] == pytest.approx(3.0)
    assert full["rpe_trans_m_median"] == pytest.approx({"n": 2, "mean": 0.003, "min": 0.002, "max": 0.004,
                                                        "spread": 0.002, "rel_spread": 2 / 3})
    assert full["rpe_rot_deg_median"] is None  # absent from every row
    assert coarse["ate_cm"]["mean"] == pytest.approx(5.0) and coarse["fps_mean"] is None
    (c,) = spread.comparisons(rows)
    assert (c["a"], c["b"], c["beyond_spread"]) == ("full", "coarse_only", True)  # |2 - 5| = 3 > max(2, 2)
    assert c["diff_cm"] == pytest.approx(-3.0) and c["max_spread_cm"] == pytest.approx(2.0)
    table = spread.report(rows)
    assert "| synthetic/walking_xyz | full | 3 | 1 | 2.00 | 1.00 | 3.00 | 2.00 | 1.00 | 3.00 (2.00) | - | 3.00 |" in table
    assert "| synthetic/walking_xyz | full | coarse_only | -3.00 | 2.00 | yes | 3 | -3.00 | 3 | 0 | 0 |" in table


def test_beyond_spread_rule():
    a = {"mean": 2.0, "spread": 1.0}
    assert not spread.beyond_spread(a, {"mean": 3.0, "spread": 0.5})  # |diff| = 1 = spread: not beyond
    assert spread.beyond_spread(a, {"mean": 3.5, "spread": 0.5})
    assert not spread.beyond_spread(a, {"mean": 4.0, "spread": 2.5})  # the larger spread counts


def test_paired_by_hand():
    rows = [row("a", 0, 1.0), row("a", 10, 3.0), row("a", 20, 2.0), row("a", 0, 9.0, seed=1, status="failed"),
            row("b", 0, 2.0), row("b", 10, 1.0), row("b", 20, 2.0), row("b", 30, 5.0), row("b", 0, 1.0, seed=1),
            row("a", 0, 7.0, sequence="tum/x", seed=None)]
    p = spread.paired(rows, "synthetic/walking_xyz", "a", "b")
    assert p == pytest.approx({"n": 3, "mean_diff": 1.0 / 3.0, "a_better": 1, "b_better": 1, "ties": 1})
    assert spread.paired(rows, "tum/x", "a", "b") == {"n": 0, "mean_diff": None, "a_better": 0, "b_better": 0, "ties": 0}


def test_parse_variant_and_items():
    assert spread.split_items("a=1, b=[1, 2],c='x,y'") == ["a=1", "b=[1, 2]", "c='x,y'"]
    assert spread.parse_variant("wdepth03:tracking.w_depth=0.3,data.resize=[320, 240]") == (
        "wdepth03", [*VARIANTS["full"], "tracking.w_depth=0.3", "data.resize=[320, 240]"])
    for bad in ("wdepth03", "full:tracking.w_depth=0.3", "a/b:x=1", "w:tracking.w_depth"):
        with pytest.raises(ValueError):
            spread.parse_variant(bad)
    assert spread.parse_ints("0,20, 40", "--starts") == [0, 20, 40]
    with pytest.raises(ValueError):
        spread.parse_ints("0,0", "--starts")


def _tum_dir(tmp_path):
    d = tmp_path / "rgbd_dataset_freiburg1_rpy"
    d.mkdir()
    return d


def test_task_grid_overrides(tmp_path):
    tum = _tum_dir(tmp_path)
    seqs = spread.sequences(["walking_xyz"], [str(tum)], None, [0, 20], 30, ["mapping.iters=3", "sensor.depth_noise=0"])
    variants = {"full": [], "coarse_only": list(VARIANTS["coarse_only"]), "w": ["tracking.w_depth=0.3"]}
    tasks = spread.spread_tasks(seqs, variants, [0, 20], [0, 1], 30, tmp_path / "out", 60.0, threads=2)
    keys = [k for k, _ in tasks]
    assert len(tasks) == 3 * 2 * 2 + 3 * 2  # synthetic: variants x starts x seeds; TUM: no seed
    assert keys[0] == ("full", "synthetic/walking_xyz", 0, 0) and ("w", "tum/rgbd_dataset_freiburg1_rpy", 20, None) in keys
    assert len({t.out for _, t in tasks}) == len(tasks)
    for (variant, seq, start, seed), t in tasks:
        ov = t.overrides
        assert t.variant == variant and t.sequence == seq and t.threads == 2 and t.timeout_s == 60.0
        assert ov[len(ov) - len(variants[variant]):] == variants[variant]  # the variant's overrides come last
        assert "mapping.iters=3" in ov and f"data.start={start}" in ov and f"data.end={start + 30}" in ov
        assert t.out == str(tmp_path / "out" / variant / seq.replace("/", "_") / (
            f"start{start}" + ("" if seed is None else f"_seed{seed}")))
        if seed is None:
            assert not any(o.startswith("data.synthetic") for o in ov) and "data.dataset=tum" in ov and "data.camera='fr1'" in ov
        else:  # generated once, long enough for the latest start; the generator override passed through
            assert f"data.synthetic_seed={seed}" in ov and "data.synthetic_frames=50" in ov
            assert "data.synthetic_overrides=[sensor.depth_noise=0]" in ov
    # --frames -1: to the end from each start, the preset's own length
    (seq,) = spread.sequences(["walking_xyz"], [], None, [0, 20], -1, [])
    (_, t), _ = spread.spread_tasks([seq], {"full": []}, [20], [0, 1], -1, tmp_path, 60.0)
    assert "data.start=20" in t.overrides and "data.end=-1" in t.overrides
    assert not any(o.startswith("data.synthetic_frames") for o in t.overrides)
    # with every 2nd frame, 30 frames span 60 sequence indices
    (seq,) = spread.sequences(["walking_xyz"], [], None, [0, 20], 30, ["data.stride=2"])
    (_, t), = spread.spread_tasks([seq], {"full": []}, [20], [0], 30, tmp_path, 60.0)
    assert "data.synthetic_frames=80" in t.overrides and "data.end=80" in t.overrides
    with pytest.raises(ValueError, match="--starts"):
        spread.sequences(["walking_xyz"], [], None, [0], 30, ["data.start=5"])


def test_check_configs_rejects_an_unknown_key(tmp_path):
    (seq,) = spread.sequences(["walking_xyz"], [], None, [0], 30, [])
    ok = spread.spread_tasks([seq], {"full": []}, [0], [0], 30, tmp_path, 60.0)
    spread.check_configs(ok)
    bad = spread.spread_tasks([seq], {"w": ["tracking.no_such_key=1"]}, [0], [0], 30, tmp_path, 60.0)
    with pytest.raises(ConfigError):
        spread.check_configs(bad)


class FakeRuns:
    """Stands in for ``run_task``: a row per task (ATE from its start), the JSON's row count seen at each call."""

    def __init__(self, json_path, fail=()):
        self.json_path, self.fail, self.ran, self.seen = json_path, set(fail), [], []

    def __call__(self, task):
        self.seen.append(len(json.loads(self.json_path.read_text())) if self.json_path.is_file() else None)
        start = next(int(o.split("=")[1]) for o in task.overrides if o.startswith("data.start="))
        self.ran.append((task.variant, task.sequence, start))
        failed = (task.variant, start) in self.fail
        return {"variant": task.variant, "sequence": task.sequence, "out": task.out, "command": "x", "psnr": 20.0,
                "ate_rmse_m": None if failed else 0.01 * (1 + start), "fps": 2.0, "frames": 10, "wall_s": 1.0,
                "status": "failed" if failed else "done", **({"error": "boom"} if failed else {})}


def test_json_rows_and_resume(tmp_path, monkeypatch):
    tum = _tum_dir(tmp_path)
    seqs = spread.sequences(["walking_xyz"], [str(tum)], None, [0, 1], 10, [])
    tasks = spread.spread_tasks(seqs, {"full": [], "coarse_only": ["tracking.enabled=false"]}, [0, 1], [3], 10,
                                tmp_path / "out", 60.0)
    path = tmp_path / "spread.json"
    fake = FakeRuns(path, fail={("coarse_only", 1)})
    monkeypatch.setattr(runner, "run_task", fake)
    rows = spread.run_spread(tasks, path, log=lambda s: None)
    assert fake.seen == [0, 1, 2, 3, 4, 5, 6, 7]  # written (atomically) after every run
    on_disk = json.loads(path.read_text())
    assert on_disk == rows and len(rows) == 8
    for r in rows:
        assert {"variant", "sequence", "start", "seed", "ate_rmse_m", "fps", "psnr", "status", "out"} <= set(r)
        assert r["seed"] == (None if r["sequence"].startswith("tum/") else 3)
        assert "rpe_trans_m_median" not in r  # the runner row had none: absent, not invented
    assert rows[0] == {"variant": "full", "sequence": "synthetic/walking_xyz", "start": 0, "seed": 3,
                       "ate_rmse_m": 0.01, "fps": 2.0, "psnr": 20.0, "frames": 10, "status": "done",
                       "out": tasks[0][1].out, "wall_s": 1.0}
    # resume: the two failed runs (coarse_only from start 1, on both sequences) run again, nothing else
    fake2 = FakeRuns(path)
    monkeypatch.setattr(runner, "run_task", fake2)
    rows2 = spread.run_spread(tasks, path, resume=True, log=lambda s: None)
    assert fake2.ran == [("coarse_only", "synthetic/walking_xyz", 1), ("coarse_only", "tum/rgbd_dataset_freiburg1_rpy", 1)]
    assert len(rows2) == 8 and all(r["status"] == "done" for r in rows2)
    assert {spread.row_key(r) for r in rows2} == {k for k, _ in tasks}
    # without --resume the file starts again
    fake3 = FakeRuns(path)
    monkeypatch.setattr(runner, "run_task", fake3)
    spread.run_spread(tasks[:1], path, log=lambda s: None)
    assert len(json.loads(path.read_text())) == 1


def test_script_end_to_end_mocked(tmp_path, monkeypatch, capsys):
    spec = importlib.util.spec_from_file_location("bench_spread_script", ROOT / "scripts" / "bench_spread.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    path = tmp_path / "s.json"
    monkeypatch.setattr(runner, "run_task", FakeRuns(path))
    argv = ["--presets", "walking_xyz", "--variants", "coarse_only", "--variant", "w:tracking.w_depth=0.3",
            "--starts", "0,2", "--seeds", "0,1", "--frames", "5", "--json", str(path), "--out", str(tmp_path / "o")]
    assert mod.main(argv) == 0
    rows = json.loads(path.read_text())
    assert sorted({(r["variant"], r["start"], r["seed"]) for r in rows}) == sorted(
        (v, s, d) for v in ("coarse_only", "w") for s in (0, 2) for d in (0, 1))
    out = capsys.readouterr().out
    assert "| synthetic/walking_xyz | coarse_only | 4 | 0 | 2.00 | 1.00 | 3.00 | 2.00 | 1.00 |" in out
    assert "| synthetic/walking_xyz | coarse_only | w | 0.00 | 2.00 | no | 4 | 0.00 | 0 | 0 | 4 |" in out
    with pytest.raises(SystemExit):
        mod.main(["--presets", "walking_xyz", "--variant", "w:tracking.no_such_key=1", "--out", str(tmp_path / "o")])
