"""dgslam.eval.realism and scripts/realism_report.py against hand-built images, depth, trajectories and folders."""
import json
import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from dgslam.data.tum_format import read_tum_poses
from dgslam.eval.rpe import rotation_angle_deg
from dgslam.eval.realism import (
    ROW_KEYS,
    RealismOptions,
    distinct_depths_near,
    grey_levels,
    laplacian_variance,
    mean_abs_change,
    measure_sequence,
    motion_rates,
    smallest_step_mm,
)

REPO = Path(__file__).resolve().parents[1]
REAL = REPO.parent / "shared" / "data" / "tum_fr1_rpy_head100"

W, H = 64, 48
FPS = 30.0
V = 0.3  # m/s along x
OMEGA = 20.0  # deg/s about y
OFFSETS = [0.0, 10.0, 5.0, 25.0, 20.0, 30.0]  # grey-level offset of each frame
HOLE_COLS = [0, 8, 0, 16, 4, 0]  # columns of frame k set to no depth
STEP_1M, STEP_2M = 15, 50  # depth PNG units (0.2 mm) between distinct values near 1 m and 2 m


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def rot_y(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


def pose_at(t: float, moving: bool = True) -> np.ndarray:
    """Camera-to-world pose of the hand-built trajectory: constant speed V along x, rate OMEGA about y
    (identity when not ``moving``)."""
    T = np.eye(4)
    if moving:
        T[:3, :3] = rot_y(OMEGA * t)
        T[:3, 3] = [V * t, 0.0, 0.0]
    return T


def quat_xyzw(R: np.ndarray) -> np.ndarray:
    """Rotation about y only: q = (0, sin(a/2), 0, cos(a/2))."""
    a = math.atan2(R[0, 2], R[0, 0])
    return np.array([0.0, math.sin(a / 2), 0.0, math.cos(a / 2)])


def texture(seed: int) -> np.ndarray:
    """Smooth random texture [H, W] in grey levels 40..160 (room for the offsets without clipping)."""
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.random((H, W)).astype(np.float32), (0, 0), 1.5)
    img = (img - img.min()) / (img.max() - img.min())
    return (40 + 120 * img).round()


def depth_units(k: int) -> np.ndarray:
    """Top half near 1 m in steps of STEP_1M units, bottom half near 2 m in steps of STEP_2M; HOLE_COLS[k] columns 0."""
    y, x = np.mgrid[0:H, 0:W]
    d = np.where(y < H // 2, 5000 + STEP_1M * ((x + y) % 9 - 4), 10000 + STEP_2M * ((x + y) % 7 - 3))
    d[:, : HOLE_COLS[k]] = 0
    return d.astype(np.uint16)


def make_folder(root: Path, moving: bool = True) -> Path:
    """A TUM-layout folder of len(OFFSETS) frames at FPS with manifest intrinsics and 100 Hz ground truth.

    Every frame shows the same texture (plus its OFFSETS brightness), so the images are those of a
    static camera whatever the ground truth says."""
    root.mkdir(parents=True)
    (root / "rgb").mkdir()
    (root / "depth").mkdir()
    t0 = 100.0
    tex = texture(0)
    rgb_lines, depth_lines = [], []
    for k, off in enumerate(OFFSETS):
        t = t0 + k / FPS
        grey = (tex + off).astype(np.uint8)
        cv2.imwrite(str(root / "rgb" / f"{t:.6f}.png"), np.repeat(grey[..., None], 3, -1))
        cv2.imwrite(str(root / "depth" / f"{t:.6f}.png"), depth_units(k))
        rgb_lines.append(f"{t:.6f} rgb/{t:.6f}.png")
        depth_lines.append(f"{t:.6f} depth/{t:.6f}.png")
    (root / "rgb.txt").write_text("# colour\n" + "\n".join(rgb_lines) + "\n")
    (root / "depth.txt").write_text("# depth\n" + "\n".join(depth_lines) + "\n")
    gt = []
    for t in np.arange(t0 - 0.05, t0 + len(OFFSETS) / FPS + 0.05, 0.01):
        T = pose_at(t - t0, moving)
        gt.append(" ".join(f"{v:.9f}" for v in [t, *T[:3, 3], *quat_xyzw(T[:3, :3])]))
    (root / "groundtruth.txt").write_text("# timestamp tx ty tz qx qy qz qw\n" + "\n".join(gt) + "\n")
    intr = {"fx": 60.0, "fy": 60.0, "cx": (W - 1) / 2, "cy": (H - 1) / 2, "width": W, "height": H}
    manifest = {"preset": "handmade", "intrinsics": intr, "config": {"sensor": {"profile": "kinect_test"}}}
    (root / "manifest.json").write_text(json.dumps(manifest))
    return root


def laplacian_variance_numpy(img: np.ndarray) -> float:
    """The 4-neighbour Laplacian with a reflect-101 border (np.pad 'reflect'), population variance."""
    p = np.pad(img.astype(np.float64), 1, mode="reflect")
    lap = p[:-2, 1:-1] + p[2:, 1:-1] + p[1:-1, :-2] + p[1:-1, 2:] - 4 * p[1:-1, 1:-1]
    return float(lap.var())


def test_grey_levels_bt601():
    rgb = np.array([[[1.0, 1.0, 1.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.5]]], np.float32)
    np.testing.assert_allclose(grey_levels(rgb), [[255.0, 0.299 * 255, 0.114 * 127.5]], rtol=1e-5)


def test_laplacian_variance_of_a_point_checkerboard_and_blur():
    # One bright pixel of value a far from the border: Laplacian -4a there, +a at 4 neighbours, mean 0 -> var 20 a^2 / N.
    img = np.zeros((40, 50))
    img[20, 25] = 10.0
    assert laplacian_variance(img) == pytest.approx(20 * 100.0 / img.size, rel=1e-12)
    y, x = np.mgrid[0:96, 0:128]
    board = np.where(((x // 8) + (y // 8)) % 2 == 0, 200.0, 50.0)
    sharp = laplacian_variance(board)
    assert sharp == pytest.approx(laplacian_variance_numpy(board), rel=1e-12)
    blurred = cv2.GaussianBlur(board, (0, 0), 2.0)
    assert laplacian_variance(blurred) == pytest.approx(laplacian_variance_numpy(blurred), rel=1e-9)
    assert laplacian_variance(blurred) < 0.2 * sharp


def test_depth_step_on_known_quantisation():
    rng = np.random.default_rng(1)
    units = 9000 + 7 * rng.integers(0, 300, (50, 60))  # 1.8 .. 2.22 m in steps of 7 units = 1.4 mm
    depth = (units / 5000.0).astype(np.float32)
    vals = distinct_depths_near(depth, 2.0, 0.03)
    assert vals.min() >= 1940000 and vals.max() <= 2060000
    assert smallest_step_mm(vals) == pytest.approx(1.4, abs=1e-9)
    assert math.isnan(smallest_step_mm(distinct_depths_near(depth, 3.0, 0.03)))


def test_motion_rates_constant_speed_and_rate_with_a_gap():
    rng = np.random.default_rng(2)
    times = np.cumsum(rng.uniform(0.02, 0.05, 12))  # uneven frame spacing
    poses = np.stack([pose_at(t) for t in times])
    valid = np.ones(len(times), bool)
    valid[5] = False
    poses[5] = np.nan  # an invalid frame: both pairs touching it are skipped
    speed, turn = motion_rates(times, poses, valid)
    assert speed == pytest.approx(V, rel=1e-9)
    assert turn == pytest.approx(OMEGA, rel=1e-9)
    assert all(math.isnan(v) for v in motion_rates(times[:1], poses[:1], valid[:1]))


def test_rotation_angle_small_and_large():  # the angle motion_rates sums (the evaluator's)
    R = np.stack([rot_y(math.degrees(1e-7)), rot_y(90.0), rot_y(179.0)])
    np.testing.assert_allclose(np.radians(rotation_angle_deg(R)), [1e-7, math.pi / 2, math.radians(179.0)], rtol=1e-7)


def test_measure_sequence_on_a_hand_built_folder(tmp_path):
    folder = make_folder(tmp_path / "tiny_seq")
    row = measure_sequence(folder, "synthetic", RealismOptions(pairs=3, resize=(W, H)))
    assert row["sequence"] == "tiny_seq" and row["kind"] == "synthetic"
    assert row["profile"] == "kinect_test" and row["preset"] == "handmade"
    assert row["frames"] == len(OFFSETS)
    assert row["depth_hole_fraction"] == pytest.approx(np.mean(HOLE_COLS) / W, abs=1e-12)
    assert row["depth_step_mm"]["1m"] == pytest.approx(STEP_1M * 0.2, abs=1e-6)
    assert row["depth_step_mm"]["2m"] == pytest.approx(STEP_2M * 0.2, abs=1e-6)
    assert math.isnan(row["depth_step_mm"]["3m"])
    assert row["brightness_change"] == pytest.approx(mean_abs_change(np.array(OFFSETS)), abs=1e-3)
    assert row["speed_mps"] == pytest.approx(V, rel=1e-5)
    assert row["turn_dps"] == pytest.approx(OMEGA, rel=1e-5)
    # The images do not move but the ground truth does: the flow matches the images, not the ground truth.
    assert row["flow_pairs"] == 3 and row["flow_patch_residual"] < 0.5 < row["flow_patch_residual_gt"]
    assert row["flow_epe_median"] > 0.5
    assert row["sharpness"] > 0


def test_flow_statistics_on_a_static_camera(tmp_path):
    folder = make_folder(tmp_path / "static_seq", moving=False)
    calls = []
    row = measure_sequence(folder, "real", RealismOptions(pairs=3, resize=(W, H)), lambda *a: calls.append(a))
    assert row["flow_cover"] > 0.9 and row["flow_epe_median"] < 0.1 and row["flow_patch_residual"] < 0.5
    assert row["speed_mps"] == 0.0 and row["turn_dps"] == 0.0
    assert calls[len(OFFSETS) - 1] == ("frames", len(OFFSETS), len(OFFSETS)) and calls[-1] == ("flow", 3, 3)


def test_cli_writes_the_contract_rows(tmp_path):
    folder = make_folder(tmp_path / "tiny_seq")
    out = tmp_path / "report.json"
    cmd = [sys.executable, str(REPO / "scripts" / "realism_report.py"), "--synthetic", str(folder), "--real", str(folder),
           "--frames", "4", "--pairs", "2", "--resize", str(W), str(H), "--json", str(out), "--sheet", str(tmp_path / "sheet.png")]  # fmt: skip
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    sheet = cv2.imread(str(tmp_path / "sheet.png"))
    th = int(round(320 * H / W))
    assert sheet.shape == (2 * th, 6 * 320, 3) and sheet.std() > 1  # two folders, three frames of colour + depth each
    assert "| tiny_seq | synthetic |" in res.stdout and "| tiny_seq | real |" in res.stdout
    rows = json.loads(out.read_text())
    assert [r["kind"] for r in rows] == ["real", "synthetic"]
    for r in rows:
        assert set(ROW_KEYS) <= set(r)
        assert r["frames"] == 4 and r["depth_step_mm"]["3m"] is None  # NaN written as null
        assert r["speed_mps"] == pytest.approx(V, rel=1e-5)
    bad = subprocess.run([sys.executable, str(REPO / "scripts" / "realism_report.py")], capture_output=True, text=True, timeout=60)
    assert bad.returncode != 0 and "at least one" in bad.stderr


@pytest.mark.skipif(not REAL.is_dir(), reason="needs ../shared/data/tum_fr1_rpy_head100")
def test_real_fr1_kinect_statistics():
    row = measure_sequence(REAL, "real", RealismOptions(frames=30, pairs=4))
    steps = row["depth_step_mm"]
    assert 1.0 <= steps["1m"] <= 4.0  # Kinect disparity quantisation, not the PNG's 0.2 mm
    assert steps["2m"] > 2.5 * steps["1m"] and steps["3m"] > steps["2m"]  # grows ~ with depth^2
    assert 0.05 < row["depth_hole_fraction"] < 0.5
    assert 0.2 < row["flow_cover"] < 0.95 and row["flow_pairs"] == 4
    # Independent reference: the raw 100 Hz ground-truth rows within the frames' time span.
    from dgslam.data.tum import TUMSequence

    ts = TUMSequence(REAL, end=30).timestamps
    times, poses, _ = read_tum_poses(REAL / "groundtruth.txt")
    m = (times >= ts[0]) & (times <= ts[-1])
    P, span = poses[m], times[m][-1] - times[m][0]
    speed = np.linalg.norm(np.diff(P[:, :3, 3], axis=0), axis=1).sum() / span
    turn = rotation_angle_deg(np.swapaxes(P[:-1, :3, :3], 1, 2) @ P[1:, :3, :3]).sum() / span
    assert row["speed_mps"] == pytest.approx(speed, rel=0.1)
    assert row["turn_dps"] == pytest.approx(turn, rel=0.1)
