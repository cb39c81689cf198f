"""TUM loader: the real frames in ../shared/data (skipped when absent) and small fixtures for bad input."""
import json
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

from dgslam.data import (
    DatasetError, DatasetWarning, GroundTruth, TUMSequence, TUM_CAMERAS, camera_from_name, load_sequence,
    parse_camera_arg,
)  # fmt: skip
from dgslam.data import loader
from dgslam.data.association import associate
from dgslam.data.config import DataConfig
from dgslam.geometry.camera import Intrinsics

SHARED = Path(__file__).resolve().parents[2] / "shared"
REAL = SHARED / "data" / "tum_fr1_rpy_head100"


def _stamps(path: Path) -> list[float]:
    return [float(ln.split()[0]) for ln in path.read_text().splitlines() if ln.strip() and not ln.startswith("#")]


def _brute_associate(a, b, max_dt):
    """TUM associate.py, literally: all candidate pairs, sorted by (diff, a, b), greedy."""
    pairs = sorted((abs(x - y), i, j) for i, x in enumerate(a) for j, y in enumerate(b) if abs(x - y) < max_dt)
    ua, ub, out = set(), set(), []
    for _, i, j in pairs:
        if i not in ua and j not in ub:
            ua.add(i), ub.add(j), out.append((i, j))
    return sorted(out, key=lambda p: a[p[0]])


# ----------------------------------------------------------------------------- real TUM frames
@pytest.mark.skipif(not REAL.is_dir(), reason="../shared/data/tum_fr1_rpy_head100 absent")
def test_real_tum_fr1_rpy():
    seq = TUMSequence(REAL)
    rgb_t, depth_t = _stamps(REAL / "rgb.txt"), _stamps(REAL / "depth.txt")
    expected = _brute_associate(rgb_t, depth_t, 0.02)
    assert len(seq) == len(expected) >= 95
    np.testing.assert_array_equal(seq.timestamps, [rgb_t[i] for i, _ in expected])
    assert seq.intrinsics == TUM_CAMERAS["fr1"].intrinsics
    assert (seq.intrinsics.fx, seq.intrinsics.fy, seq.intrinsics.cx, seq.intrinsics.cy) == (517.3, 516.5, 318.6, 255.3)
    f = seq[0]
    assert f.rgb.shape == (480, 640, 3) and f.rgb.dtype == np.float32 and 0 <= f.rgb.min() and f.rgb.max() <= 1
    assert f.depth.shape == (480, 640) and f.depth.dtype == np.float32
    raw = cv2.imread(str(seq.records[0].depth_path), cv2.IMREAD_UNCHANGED)
    np.testing.assert_allclose(f.depth, raw.astype(np.float32) / 5000.0)
    med = float(np.median(f.depth[f.depth > 0]))
    assert 0.5 < med < 3.0, med
    assert (f.depth > 0).mean() > 0.5
    # ground truth: one finite pose per frame, the nearest row of groundtruth.txt
    gt = seq.ground_truth
    assert isinstance(gt, GroundTruth) and gt.poses.shape == (len(seq), 4, 4) and gt.poses.dtype == np.float64
    assert gt.valid.all() and np.isfinite(gt.poses).all()
    rows = np.loadtxt(REAL / "groundtruth.txt")
    k = int(np.argmin(np.abs(rows[:, 0] - seq.timestamps[5])))
    np.testing.assert_allclose(gt.poses[5, :3, 3], rows[k, 1:4], atol=1e-12)
    R = gt.poses[5, :3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)
    # a frame carries no pose at all
    assert not any("pose" in name or "gt" in name for name in vars(f))


@pytest.mark.skipif(not REAL.is_dir(), reason="../shared/data/tum_fr1_rpy_head100 absent")
def test_real_tum_options_and_undistort():
    seq = TUMSequence(REAL, start=10, end=40, stride=3, resize=(320, 240), crop_edge=4, depth_trunc=1.5, undistort=True)
    assert len(seq) == 10
    full = TUMSequence(REAL)
    np.testing.assert_array_equal(seq.timestamps, full.timestamps[10:40:3])
    intr = seq.intrinsics
    assert (intr.width, intr.height) == (312, 232)
    # undistorted onto a pinhole camera zoomed so that no output pixel falls outside the sensor (fr1: ~5 % tighter)
    assert 517.3 / 2 < intr.fx < 1.15 * 517.3 / 2
    raw = TUMSequence(REAL, start=10, end=40, stride=3, resize=(320, 240), crop_edge=4)
    assert raw.intrinsics.fx == pytest.approx(517.3 / 2) and raw.intrinsics.cx == pytest.approx((318.6 + 0.5) / 2 - 0.5 - 4)
    f = seq[2]
    assert f.rgb.shape == (232, 312, 3) and f.depth.shape == (232, 312)
    assert f.depth.max() <= 1.5 and f.intrinsics == intr and f.index == 2
    assert seq.ground_truth.poses.shape == (10, 4, 4)
    # undistortion moves pixels (fr1 has strong radial distortion) and keeps depth values (nearest)
    a = TUMSequence(REAL, end=1)[0]
    b = TUMSequence(REAL, end=1, undistort=True)[0]
    assert np.abs(a.rgb - b.rgb).mean() > 0.01
    assert (b.rgb.sum(-1) == 0).mean() < 1e-3  # no black (invalid) border
    vals = set(np.unique(b.depth[b.depth > 0]).tolist())
    assert vals <= set(np.unique(a.depth).tolist())


# ----------------------------------------------------------------------------- fixtures
SMALL = Intrinsics(40.0, 40.0, 15.5, 11.5, 32, 24)


def write_tum(folder: Path, n=6, rgb_dt=0.0, gt=True, size=(32, 24), manifest=True, seed=0) -> Path:
    """A TUM-layout folder with n frames at 30 Hz (depth offset by rgb_dt s) and 100 Hz ground truth."""
    rng = np.random.default_rng(seed)
    (folder / "rgb").mkdir(parents=True)
    (folder / "depth").mkdir()
    w, h = size
    t0 = 1000.0
    rl, dl = ["# color images", "# timestamp filename"], ["# depth maps"]
    for i in range(n):
        t = t0 + i / 30.0
        cv2.imwrite(str(folder / f"rgb/{t:.6f}.png"), rng.integers(0, 255, (h, w, 3), dtype=np.uint8))
        cv2.imwrite(str(folder / f"depth/{t + rgb_dt:.6f}.png"), np.full((h, w), 5000 + 100 * i, np.uint16))
        rl.append(f"{t:.6f} rgb/{t:.6f}.png")
        dl.append(f"{t + rgb_dt:.6f} depth/{t + rgb_dt:.6f}.png")
    (folder / "rgb.txt").write_text("\n".join(rl) + "\n")
    (folder / "depth.txt").write_text("\n".join(dl) + "\n")
    if gt:
        lines = ["# timestamp tx ty tz qx qy qz qw"]
        for k in range(int(n / 30.0 * 100) + 20):
            t = t0 - 0.05 + k / 100.0
            lines.append(f"{t:.4f} {0.1 * k:.4f} 0 0 0 0 0 1")
        (folder / "groundtruth.txt").write_text("\n".join(lines) + "\n")
    if manifest:
        m = dict(fx=SMALL.fx, fy=SMALL.fy, cx=SMALL.cx, cy=SMALL.cy, width=SMALL.width, height=SMALL.height)
        (folder / "manifest.json").write_text(json.dumps({"intrinsics": m}))
    return folder


def test_association_matches_brute_force_oracle():
    rng = np.random.default_rng(3)
    for _ in range(20):
        a = np.sort(rng.uniform(0, 2, rng.integers(1, 40)))
        b = rng.uniform(0, 2, rng.integers(1, 40))
        ia, ib = associate(a, b, 0.03)
        assert list(zip(ia.tolist(), ib.tolist())) == _brute_associate(a.tolist(), b.tolist(), 0.03)


def test_fixture_manifest_intrinsics_and_gt_nearest(tmp_path):
    seq = TUMSequence(write_tum(tmp_path / "s"))
    assert seq.intrinsics == SMALL and len(seq) == 6
    np.testing.assert_allclose(seq[3].depth, 5300 / 5000.0)
    # frame 3 at t0 + 0.1 s; gt rows at t0 - 0.05 + k/100 with x = 0.1 k -> nearest k = 15, x = 1.5
    assert seq.ground_truth.poses[3, 0, 3] == pytest.approx(1.5)
    interp = TUMSequence(tmp_path / "s", gt_interpolate=True)
    t = interp.timestamps[1]  # t0 + 1/30: between rows 8 and 9
    assert interp.ground_truth.poses[1, 0, 3] == pytest.approx(10 * (t - 1000.0 + 0.05), abs=1e-6)


def test_camera_names_and_parse():
    assert camera_from_name("/x/rgbd_dataset_freiburg1_desk") == "fr1"
    assert camera_from_name("data/tum/rgbd_dataset_freiburg2_desk_with_person") == "fr2"
    assert camera_from_name("fr3_walking") == "fr3"
    assert camera_from_name("data/fr1_copies/rgbd_dataset_freiburg3_x") == "fr3"
    assert camera_from_name("rgbd_bonn_balloon") is None and camera_from_name("frame12") is None
    assert parse_camera_arg("fr2") == TUM_CAMERAS["fr2"].intrinsics
    assert parse_camera_arg("500,501,320,240") == Intrinsics(500, 501, 320, 240, 640, 480)
    assert parse_camera_arg("1,2,3,4,64,48").width == 64
    with pytest.raises(ValueError, match="fr4"):
        parse_camera_arg("fr4")
    assert TUM_CAMERAS["fr1"].distortion == (0.2624, -0.9531, -0.0054, 0.0026, 1.1633)
    assert TUM_CAMERAS["fr2"].distortion == (0.2312, -0.7849, -0.0033, -0.0001, 0.9172)
    assert not TUM_CAMERAS["fr3"].distorted and TUM_CAMERAS["fr3"].intrinsics.as_tuple() == (535.4, 539.2, 320.1, 247.6)


def test_bad_inputs_name_path_and_line(tmp_path):
    with pytest.raises(DatasetError, match="missing sequence folder: .*nowhere"):
        TUMSequence(tmp_path / "nowhere")
    s = write_tum(tmp_path / "a")
    (s / "rgb.txt").write_text((s / "rgb.txt").read_text() + "12x3 rgb/foo.png\n")
    with pytest.raises(DatasetError, match=r"rgb\.txt:9: timestamp '12x3'"):
        TUMSequence(s)
    s = write_tum(tmp_path / "b")
    (s / "depth.txt").unlink()
    with pytest.raises(DatasetError, match=r"missing file: .*b/depth\.txt"):
        TUMSequence(s)
    s = write_tum(tmp_path / "c", rgb_dt=0.5)  # depth half a second away: nothing associates
    with pytest.raises(DatasetError, match="empty association"):
        TUMSequence(s)
    s = write_tum(tmp_path / "d")
    with pytest.raises(DatasetError, match="no frames selected"):
        TUMSequence(s, start=10)
    with pytest.raises(DatasetError, match="stride"):
        TUMSequence(s, stride=0)
    with pytest.raises(DatasetError, match="cannot tell the camera"):
        TUMSequence(write_tum(tmp_path / "e", manifest=False))
    assert TUMSequence(tmp_path / "e", camera="40,40,15.5,11.5,32,24").intrinsics == SMALL
    with pytest.raises(DatasetError, match="fr7"):
        TUMSequence(tmp_path / "e", camera="fr7")


def test_missing_and_truncated_images_error_or_skip(tmp_path):
    s = write_tum(tmp_path / "m")
    victim = sorted((s / "rgb").iterdir())[2]
    victim.unlink()
    with pytest.raises(DatasetError, match=rf"missing colour image .*{victim.name}.*rgb\.txt:5"):
        TUMSequence(s)
    with pytest.warns(DatasetWarning, match=victim.name):
        seq = TUMSequence(s, on_bad_frame="skip")
    assert len(seq) == 5

    s = write_tum(tmp_path / "t")
    victim = sorted((s / "depth").iterdir())[1]
    victim.write_bytes(victim.read_bytes()[:-40])
    seq = TUMSequence(s)  # lazy: construction does not read images
    with pytest.raises(DatasetError, match=rf"frame 1 .*truncated PNG.*{victim.name}"):
        seq[1]
    with pytest.raises(DatasetError, match="truncated"):
        list(seq)
    seq = TUMSequence(s, on_bad_frame="skip")
    with pytest.warns(DatasetWarning, match="truncated"):
        frames = list(seq)
    assert [f.index for f in frames] == [0, 2, 3, 4, 5]

    s = write_tum(tmp_path / "g")
    victim = sorted((s / "rgb").iterdir())[0]
    victim.write_bytes(b"not an image at all")
    with pytest.raises(DatasetError, match=f"unreadable colour image: .*{victim.name}"):
        TUMSequence(s)[0]


def test_size_mismatch(tmp_path):
    s = write_tum(tmp_path / "z")
    d = sorted((s / "depth").iterdir())[0]
    cv2.imwrite(str(d), np.zeros((20, 30), np.uint16))
    with pytest.raises(DatasetError, match="differ in size"):
        TUMSequence(s)[0]
    s = write_tum(tmp_path / "y", size=(40, 30))  # manifest says 32 x 24
    with pytest.raises(DatasetError, match="does not match the calibration"):
        TUMSequence(s)[0]


def test_nonfinite_ground_truth_row(tmp_path):
    s = write_tum(tmp_path / "n")
    lines = (s / "groundtruth.txt").read_text().splitlines()
    lines[10] = "1000.0500 nan 0 0 0 0 0 1"
    (s / "groundtruth.txt").write_text("\n".join(lines) + "\n")
    # ground truth is for scoring only: the row is warned about and left out, whatever on_bad_frame says
    for mode in ("error", "skip"):
        with pytest.warns(DatasetWarning, match=r"groundtruth\.txt:11"):
            seq = TUMSequence(s, on_bad_frame=mode)
        assert seq.ground_truth.valid.all() and seq.ground_truth_error is None


def test_ground_truth_far_from_frames_is_flagged(tmp_path):
    s = write_tum(tmp_path / "f", n=6)
    lines = (s / "groundtruth.txt").read_text().splitlines()
    keep = [ln for ln in lines if ln.startswith("#") or float(ln.split()[0]) < 1000.08]
    (s / "groundtruth.txt").write_text("\n".join(keep) + "\n")
    with pytest.warns(DatasetWarning, match="no ground-truth pose"):
        seq = TUMSequence(s)
    assert seq.ground_truth.valid.tolist() == [True, True, True, False, False, False]
    assert np.isnan(seq.ground_truth.poses[4]).all()
    (s / "groundtruth.txt").write_text("# empty of matches\n5.0 0 0 0 0 0 0 1\n")
    with pytest.warns(DatasetWarning, match="ground truth not used.*empty association"):
        seq = TUMSequence(s)
    assert seq.ground_truth is None and "empty association" in seq.ground_truth_error
    assert len(seq) == 6  # the frames load as before


def test_unusable_ground_truth_file_does_not_stop_loading(tmp_path):
    s = write_tum(tmp_path / "u", n=4)
    (s / "groundtruth.txt").write_text("1000.0 0 0 0 0 0 0 1\n1000.05 one two three\n")
    with pytest.warns(DatasetWarning, match=r"ground truth not used.*groundtruth\.txt:2"):
        seq = TUMSequence(s)
    assert seq.ground_truth is None and "groundtruth.txt:2" in seq.ground_truth_error
    assert seq[3].depth.shape == seq[0].depth.shape


def test_load_sequence_config_and_synthetic_hook(tmp_path, monkeypatch):
    write_tum(tmp_path / "root" / "seqA")
    seq = load_sequence(DataConfig(dataset="tum", root=str(tmp_path / "root"), sequence="seqA", stride=2, resize=[16, 12]))
    assert len(seq) == 3 and seq.intrinsics == SMALL.scaled(16, 12) and seq[0].rgb.shape == (12, 16, 3)
    with pytest.raises(DatasetError, match="data.sequence is empty"):
        load_sequence(DataConfig(dataset="tum", root=str(tmp_path)))
    calls = {}

    def fake_ensure(preset, seed, num_frames, cache_dir, overrides=()):
        calls.update(preset=preset, seed=seed, num_frames=num_frames, cache_dir=cache_dir, overrides=list(overrides))
        return write_tum(tmp_path / "gen")

    monkeypatch.setattr(loader, "ensure_sequence", fake_ensure)
    cfg = DataConfig(dataset="synthetic", synthetic_seed=7, synthetic_frames=6, cache_dir=str(tmp_path / "c"),
                     synthetic_overrides=["scene.people=2"])  # fmt: skip
    seq = load_sequence(cfg)
    assert calls == dict(preset=cfg.synthetic_preset, seed=7, num_frames=6, cache_dir=str(tmp_path / "c"), overrides=["scene.people=2"])
    assert seq.intrinsics == SMALL and len(seq) == 6 and seq.ground_truth is not None


def test_tum_config_files():
    from dgslam.slam.config import load_slam_config

    root = Path(__file__).resolve().parents[1] / "configs" / "tum"
    expect = {
        "walking_xyz": ("freiburg3_walking_xyz", "fr3"), "walking_static": ("freiburg3_walking_static", "fr3"),
        "walking_halfsphere": ("freiburg3_walking_halfsphere", "fr3"), "walking_rpy": ("freiburg3_walking_rpy", "fr3"),
        "sitting_xyz": ("freiburg3_sitting_xyz", "fr3"), "desk_person": ("freiburg2_desk_with_person", "fr2"),
        "long_office": ("freiburg3_long_office_household", "fr3"),
    }  # fmt: skip
    for name, (folder, cam) in expect.items():
        c = load_slam_config(root / f"{name}.yaml")
        assert c.data.dataset == "tum" and c.data.sequence == f"tum/rgbd_dataset_{folder}"
        assert c.data.camera == cam == camera_from_name(c.data.sequence)


def test_manifest_readout_ms_both_layouts_and_the_ideal_sensor(tmp_path):
    import json as _json

    from dgslam.data.tum import manifest_readout_ms

    cases = {"new": ({"sensor": {"profile": "realistic", "values_used": {"readout_ms": 25.0}}}, 25.0),
             "old": ({"sensor": {"profile": "realistic", "readout_ms": 30}}, 30.0),
             "ideal": ({"sensor": {"profile": "ideal", "values_used": {"readout_ms": 25.0}}}, None),
             "none": ({"intrinsics": {}}, None)}
    for name, (manifest, want) in cases.items():
        d = tmp_path / name
        d.mkdir()
        (d / "manifest.json").write_text(_json.dumps(manifest))
        assert manifest_readout_ms(d) == want, name
    assert manifest_readout_ms(tmp_path / "absent") is None
