"""ScanNet loader on a small fixture in the SensReader export layout."""
from pathlib import Path

import cv2
import numpy as np
import pytest

from dgslam.data import DatasetError, DatasetWarning, ScanNetSequence, load_sequence
from dgslam.slam.config import load_slam_config

ROOT = Path(__file__).resolve().parents[1]
K_DEPTH = np.array([[577.59, 0, 318.91, 0], [0, 578.73, 242.68, 0], [0, 0, 1, 0], [0, 0, 0, 1]])


def write_scannet(folder: Path, n=5, bad_pose=(2,)) -> Path:
    for d in ("color", "depth", "pose", "intrinsic"):
        (folder / d).mkdir(parents=True)
    np.savetxt(folder / "intrinsic" / "intrinsic_depth.txt", K_DEPTH)
    for i in range(n):
        col = np.zeros((968, 1296, 3), np.uint8)
        col[:, :648] = (0, 0, 255)  # left half red (BGR), right half black
        cv2.imwrite(str(folder / "color" / f"{i}.jpg"), col)
        cv2.imwrite(str(folder / "depth" / f"{i}.png"), np.full((480, 640), 1500 + i, np.uint16))
        T = np.eye(4)
        T[:3, 3] = [i * 0.1, 0, 0]
        if i in bad_pose:
            T[:] = -np.inf
        np.savetxt(folder / "pose" / f"{i}.txt", T)
    return folder


def test_scannet_layout_resize_depth_and_flagged_poses(tmp_path):
    s = write_scannet(tmp_path / "scene0000_00")
    with pytest.warns(DatasetWarning, match=r"1 of 5 frames have non-finite poses.*pose/2\.txt"):
        seq = ScanNetSequence(s)
    i = seq.intrinsics
    assert (i.fx, i.fy, i.cx, i.cy, i.width, i.height) == (577.59, 578.73, 318.91, 242.68, 640, 480)
    f = seq[3]
    assert f.rgb.shape == (480, 640, 3) and f.depth.shape == (480, 640)
    assert f.rgb[240, 100, 0] > 0.95 and f.rgb[240, 600, 0] < 0.05  # resized, still red left / black right
    np.testing.assert_allclose(f.depth, 1.503)  # millimetres -> metres
    gt = seq.ground_truth
    assert gt.valid.tolist() == [True, True, False, True, True]
    assert np.isnan(gt.poses[2]).all() and gt.poses[3, 0, 3] == pytest.approx(0.3)
    np.testing.assert_allclose(seq.timestamps, np.arange(5) / 30.0)


def test_scannet_numeric_order_and_stride(tmp_path):
    s = write_scannet(tmp_path / "s", n=12, bad_pose=())
    seq = ScanNetSequence(s, stride=5)
    assert [r.name for r in seq.records] == ["0", "5", "10"]
    assert seq.ground_truth.poses[2, 0, 3] == pytest.approx(1.0)


def test_scannet_bad_inputs(tmp_path):
    s = write_scannet(tmp_path / "a", bad_pose=())
    (s / "intrinsic" / "intrinsic_depth.txt").write_text("1 2 3\n")
    with pytest.raises(DatasetError, match=r"intrinsic_depth\.txt: expected a 4x4"):
        ScanNetSequence(s)
    s = write_scannet(tmp_path / "b", bad_pose=())
    (s / "depth" / "3.png").unlink()
    with pytest.raises(DatasetError, match="colour or depth but not both"):
        ScanNetSequence(s)
    with pytest.warns(DatasetWarning):
        assert len(ScanNetSequence(s, on_bad_frame="skip")) == 4
    s = write_scannet(tmp_path / "c", bad_pose=())
    (s / "pose" / "1.txt").write_text("1 0 0\nfoo\n")
    with pytest.raises(DatasetError, match=r"pose/1\.txt"):
        ScanNetSequence(s)
    s = write_scannet(tmp_path / "d", bad_pose=())
    (s / "color" / "4.jpg").write_bytes((s / "color" / "4.jpg").read_bytes()[:2000])
    with pytest.raises(DatasetError, match=r"frame 4 .*truncated JPEG.*4\.jpg"):
        ScanNetSequence(s)[4]
    with pytest.raises(DatasetError, match="missing folder"):
        ScanNetSequence(tmp_path / "d" / "color")


def test_scannet_configs(tmp_path):
    write_scannet(tmp_path / "scannet" / "scene0059_00", bad_pose=())
    cfg = load_slam_config(ROOT / "configs" / "scannet" / "scene0059_00.yaml", [f"data.root={tmp_path}"])
    seq = load_sequence(cfg.data)
    assert seq.intrinsics.width == 640 - 2 * cfg.data.crop_edge and len(seq) == 5
    for sc in ["0000_00", "0059_00", "0106_00", "0169_00", "0181_00", "0207_00"]:
        c = load_slam_config(ROOT / "configs" / "scannet" / f"scene{sc}.yaml")
        assert c.data.dataset == "scannet" and c.data.sequence == f"scannet/scene{sc}"
