"""scripts/check_same.py's comparisons (no SLAM run): identical run folders pass; a 1-ulp change of a pose, one byte
of a PLY, a numeric metric are each reported; an ignored timing key is not."""
from __future__ import annotations

import importlib.util
import json
import math
import shutil
import struct
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def cs():
    spec = importlib.util.spec_from_file_location("check_same_script", ROOT / "scripts" / "check_same.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclasses look their module up there
    try:
        spec.loader.exec_module(mod)
        yield mod
    finally:
        sys.modules.pop(spec.name, None)


HEADER = ("ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
          "property float z\nproperty float opacity\nend_header\n")
METRICS = {"status": "done", "frames": 40, "keyframes": 5, "ate_rmse_m": 0.050404770144297756, "partial": False,
           "wall_s": 6.74, "fps": 7.79, "peak_mb": 430.2, "setup_s": 1.49, "sequence": "/tmp/a",
           "setup": {"kernel": "installed", "models_s": 1.47},
           "timing_s": {"frontend": 2.58, "mapping": 2.24},
           "trace": [[4, 0.295, 394.3, 0, 1], [8, 0.635, 395.2, 3265, 2]],
           "mapping": {"novelty": [1.0, 0.4991], "iters": 44}, "losses": []}


def _run_folder(path: Path, metrics: dict) -> Path:
    path.mkdir(parents=True)
    (path / "traj_est.txt").write_text(
        "# timestamp tx ty tz qx qy qz qw (camera-to-world, metres)\n"
        "1000.000000000 -0.000000000 -0.000000000 -0.000000000 0.000000000 0.000000000 0.000000000 1.000000000\n"
        "1000.033333000 0.003004858 -0.005711895 -0.009196688 -0.002155575 -0.000274142 0.000131541 0.999997631\n")
    body = b"".join(struct.pack("<4f", i, 2.0 * i, -1.0, 0.5) for i in range(3))
    (path / "map.ply").write_bytes(HEADER.encode() + body)
    (path / "metrics.json").write_text(json.dumps(metrics))
    return path


@pytest.fixture
def pair(tmp_path):
    return _run_folder(tmp_path / "ref", METRICS), _run_folder(tmp_path / "new", METRICS)


def test_identical_folders_pass(cs, pair):
    c = cs.compare_runs(*pair)
    assert all(v["same"] for v in c.values()), c


def test_one_ulp_in_a_pose_is_reported_with_its_line(cs, pair):
    traj = pair[1] / "traj_est.txt"
    traj.write_text(traj.read_text().replace("0.003004858", "0.003004859"))
    c = cs.compare_runs(*pair)
    assert not c["traj"]["same"] and c["map"]["same"] and c["metrics"]["same"]
    assert c["traj"]["first_line"] == 3 and "0.003004859" in c["traj"]["line_b"]
    assert c["traj"]["max_dtrans_m"] == pytest.approx(1e-9, rel=1e-3) and c["traj"]["max_dquat"] == 0.0
    assert "line 3" in cs.describe("traj", c["traj"])


def test_one_byte_of_the_ply_is_reported_with_its_vertex(cs, pair):
    ply = pair[1] / "map.ply"
    data = bytearray(ply.read_bytes())
    at = len(HEADER) + 16 + 4  # vertex 1, property y
    data[at] ^= 0x01
    ply.write_bytes(bytes(data))
    c = cs.compare_runs(*pair)["map"]
    assert not c["same"] and c["first_byte"] == at
    assert c["vertices_differing"] == 1 and c["first_vertex"] == 1 and c["first_property"] == "y"
    assert 0.0 < c["max_abs"] < 1e-5
    assert "vertices differ" in cs.describe("map", c)


def test_a_changed_metric_is_reported_and_ignored_keys_are_not(cs, tmp_path):
    timing = {**METRICS, "wall_s": 9.0, "fps": 1.0, "peak_mb": 999.0, "setup_s": 3.0, "sequence": "/elsewhere",
              "setup": {"kernel": "installed", "models_s": 9.9}, "timing_s": {"frontend": 1.0},
              "trace": [[4, 9.9, 999.9, 0, 1], [8, 1.1, 111.1, 3265, 2]]}
    ref = _run_folder(tmp_path / "ref", METRICS)
    assert cs.compare_runs(ref, _run_folder(tmp_path / "timing", timing))["metrics"]["same"]
    for change, path in (({"ate_rmse_m": math.nextafter(METRICS["ate_rmse_m"], 1.0)}, "ate_rmse_m"),  # 1 ulp
                         ({"mapping": {"novelty": [1.0, 0.4992], "iters": 44}}, "mapping.novelty.1"),
                         ({"trace": [[4, 0.295, 394.3, 0, 1], [8, 0.635, 395.2, 3266, 2]]}, "trace.1.3"),
                         ({"frames": 40.0}, "frames"),  # 40 and 40.0 are not the same JSON
                         ({"partial": 0}, "partial"),
                         ({"setup": {"kernel": "jit", "models_s": 1.47}}, "setup.kernel")):
        other = _run_folder(tmp_path / f"new_{path}", {**METRICS, **change})
        m = cs.compare_runs(ref, other)["metrics"]
        assert not m["same"] and [d[0] for d in m["differences"]] == [path], (path, m)
    new_timer = cs.compare_metrics(METRICS, {**METRICS, "render_s": 2.0})
    assert "IGNORED_METRICS" in cs.describe("metrics", new_timer)  # a new timing key: the hint to list it
    extra = _run_folder(tmp_path / "extra", {**METRICS, "relocalisations": 1})
    m = cs.compare_runs(ref, extra)["metrics"]
    assert m["differences"] == [["relocalisations", "<missing>", 1]]


def test_resume_keys_ignored_only_for_resume(cs, tmp_path):
    ref = _run_folder(tmp_path / "ref", METRICS)
    resumed = _run_folder(tmp_path / "resumed", {**METRICS, "resumes": 2, "resumed_at_frame": 30})
    assert not cs.compare_runs(ref, resumed)["metrics"]["same"]
    assert cs.compare_runs(ref, resumed, {**cs.IGNORED_METRICS, **cs.RESUME_IGNORED})["metrics"]["same"]


def test_missing_file_is_a_difference(cs, pair):
    (pair[1] / "map.ply").unlink()
    c = cs.compare_runs(*pair)["map"]
    assert not c["same"] and "missing" in c["error"]


def test_bad_ref_is_one_line(cs):
    with pytest.raises(ValueError, match="is not a commit"):
        cs.resolve_ref("no-such-revision-xyz")
    assert len(cs.resolve_ref("HEAD")) == 40


def test_table_marks_differences(cs, pair):
    traj = pair[1] / "traj_est.txt"
    traj.write_text(traj.read_text().replace("0.999997631", "0.999997632"))
    row = {"case": "walking_xyz", "status": "different", "problems": [], "ref_seconds": 1.0, "ref_cached": True,
           "new_seconds": 2.0, "ate_ref_m": 0.05, "ate_new_m": 0.05, "compare": cs.compare_runs(*pair)}
    text = cs.table([row, {"case": "fr1_rpy", "status": "skipped", "why": "no ../shared", "problems": []}])
    assert "| walking_xyz | DIFF | same | same | 5.000 | 5.000 | 1 (cached) / 2 |" in text
    assert "| fr1_rpy | skipped |" in text and "quaternion 1e-09" in text


def test_quick_and_full_sets_have_the_same_cases(cs, tmp_path):
    quick, full = cs.cases(True, tmp_path), cs.cases(False, tmp_path)
    assert [c.name for c in quick] == [c.name for c in full]
    assert {c.name for c in full if cs.skip_reason(c)} == {"fr1_rpy"}  # tmp_path holds no ../shared data
    with pytest.raises(ValueError, match="unknown nope"):
        cs.select(full, "crowd,nope")
    shutil.rmtree(tmp_path, ignore_errors=True)


def test_trace_gaussians_ignored_only_in_pipelined_runs(cs, tmp_path):
    ref = _run_folder(tmp_path / "ref", METRICS)
    other = _run_folder(tmp_path / "new", {**METRICS, "trace": [[4, 0.295, 394.3, 0, 1], [8, 0.635, 395.2, 2909, 2]]})
    case = cs.cases(True, tmp_path)[0]
    assert cs.compare_runs(ref, other, cs.metric_ignores(case, ()))["metrics"]["same"]
    m = cs.compare_runs(ref, other, cs.metric_ignores(case, ("slam.pipelined=false",)))["metrics"]
    assert [d[0] for d in m["differences"]] == ["trace.1.3"]


def test_a_removed_metric_passes_only_missing_and_at_its_documented_value(cs):
    ref = {"mapping": {"skipped": 0, "iters": 5}}
    assert cs.compare_metrics(ref, {"mapping": {"iters": 5}})["same"]
    assert not cs.compare_metrics({"mapping": {"skipped": 1, "iters": 5}}, {"mapping": {"iters": 5}})["same"]
    assert not cs.compare_metrics(ref, {"mapping": {"skipped": 1, "iters": 5}})["same"]


def test_an_added_metric_passes_only_missing_on_the_reference_side(cs):
    ref = {"ate_rmse_m": 0.01}
    assert cs.compare_metrics(ref, {"ate_rmse_m": 0.01, "rpe_trans_m_median": 0.004})["same"]
    assert not cs.compare_metrics({**ref, "rpe_trans_m_median": 0.003}, {**ref, "rpe_trans_m_median": 0.004})["same"]
    assert not cs.compare_metrics(ref, {**ref, "not_a_documented_addition": 1})["same"]
