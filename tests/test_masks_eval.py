"""Mask scoring (dgslam.masks.evaluate) and scripts/eval_masks.py on a small hand-made TUM-layout sequence."""
import json
import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import torch

from dgslam.data.tum import TUMSequence
from dgslam.geometry import se3
from dgslam.masks.config import MasksConfig, SemanticConfig
from dgslam.masks.evaluate import MaskCounts, evaluate_sequence, mask_grid
from dgslam.masks.semantic import make_semantic_provider
from test_masks import INTR, WALL, pose, render

ROOT = Path(__file__).resolve().parents[1]


def write_sequence(folder: Path, n: int = 7, moving: bool = True) -> list:
    """A box sliding along a wall while the camera drifts; TUM layout plus dynamic_mask/ and semantic_mask/."""
    for sub in ("rgb", "depth", "dynamic_mask", "semantic_mask"):
        (folder / sub).mkdir(parents=True, exist_ok=True)
    rgb_lines, depth_lines, gt_lines, poses = [], [], [], []
    for k in range(n):
        t = 1.0 + k / 30
        name = f"{t:.6f}"
        T = pose(0.02 * k, 0.0, 0.0, 0.0, 0.01 * k, 0.0)
        x0 = -0.8 + (0.15 * k if moving else 0.0)
        box = (1.5, x0, x0 + 0.4, -0.3, 0.3)
        depth = render(T, [WALL, box]).numpy()
        dyn = (render(T, [box]).numpy() > 0) if moving else np.zeros_like(depth, bool)
        sem = dyn.copy()
        sem[: INTR.height // 2] = False  # the "segmenter" finds only the lower half of the object
        rgb = np.full((INTR.height, INTR.width, 3), 100, np.uint8)
        cv2.imwrite(str(folder / "rgb" / f"{name}.png"), rgb)
        cv2.imwrite(str(folder / "depth" / f"{name}.png"), np.round(depth * 5000).astype(np.uint16))
        cv2.imwrite(str(folder / "dynamic_mask" / f"{name}.png"), dyn.astype(np.uint8) * 255)
        cv2.imwrite(str(folder / "semantic_mask" / f"{name}.png"), sem.astype(np.uint8) * 255)
        rgb_lines.append(f"{name} rgb/{name}.png")
        depth_lines.append(f"{name} depth/{name}.png")
        tq = se3.pose_to_tq(T)
        gt_lines.append(name + " " + " ".join(f"{v:.9f}" for v in torch.cat(tq).tolist()))
        poses.append(T.numpy())
    (folder / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (folder / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    (folder / "groundtruth.txt").write_text("\n".join(gt_lines) + "\n")
    i = INTR
    (folder / "manifest.json").write_text(json.dumps({"intrinsics": dict(fx=i.fx, fy=i.fy, cx=i.cx, cy=i.cy, width=i.width, height=i.height)}))
    return poses


def test_mask_counts():
    c = MaskCounts()
    pred = np.array([[1, 1, 0, 0]], bool)
    gt = np.array([[1, 0, 1, 0]], bool)
    c.add(pred, gt, np.array([[1, 1, 1, 1]], bool))
    c.add(pred, gt, np.array([[1, 0, 0, 1]], bool))  # only the TP and the TN pixel count
    m = c.metrics()
    assert (c.tp, c.fp, c.fn, c.valid, c.frames) == (2, 1, 1, 6, 2)
    assert m["iou"] == 0.5 and m["precision"] == 2 / 3 and m["recall"] == 2 / 3 and m["marked"] == 0.5
    assert math.isnan(MaskCounts().metrics()["iou"])


def test_evaluate_sequence_moving_box(tmp_path):
    write_sequence(tmp_path / "seq")
    seq = TUMSequence(tmp_path / "seq")
    assert seq.intrinsics == INTR
    prov = make_semantic_provider(SemanticConfig(provider="synthetic"), tmp_path / "seq")
    plain = evaluate_sequence(seq, seq.ground_truth.poses, MasksConfig(window=3, segment_fill=False), prov, 2, progress=False)
    w = plain.counts["warp"].metrics()
    # keyframe 2 sees only keyframe 0, where a quarter of the box overlaps itself: that part is missed ...
    assert w["precision"] > 0.95 and 0.8 < w["recall"] < 0.95
    cfg = MasksConfig(window=3, e_th=0.6)
    score = evaluate_sequence(seq, seq.ground_truth.poses, cfg, prov, kf_stride=2, grid_frames=(4,), progress=False)
    w, s, f = (score.counts[k].metrics() for k in ("warp", "semantic", "fused"))
    assert f["frames"] == 3  # keyframes 2, 4, 6 (0 has no window)
    assert s["precision"] == 1.0 and 0.3 < s["recall"] < 0.7  # the prior finds the lower half only
    # ... and the segment fill completes it: the box is one depth segment, mostly marked
    assert w["precision"] > 0.95 and w["recall"] > 0.99
    assert f["recall"] >= max(w["recall"], s["recall"]) and f["iou"] >= max(w["iou"], s["iou"])
    assert len(score.samples) == 1
    img = mask_grid(score.samples)
    assert img.ndim == 3 and img.shape[2] == 3 and img.shape[1] == 6 * (INTR.width // 2 + 4)


def test_evaluate_sequence_static_marks_nothing(tmp_path):
    write_sequence(tmp_path / "seq", moving=False)
    seq = TUMSequence(tmp_path / "seq")
    score = evaluate_sequence(seq, seq.ground_truth.poses, MasksConfig(), make_semantic_provider(SemanticConfig(), None), 1, progress=False)
    m = score.counts["fused"].metrics()
    assert m["frames"] == 6 and m["marked"] < 0.005 and math.isnan(m["recall"])


def test_eval_masks_script(tmp_path):
    write_sequence(tmp_path / "box")
    out = tmp_path / "rows.json"
    r = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "eval_masks.py"), "--presets", "", "--seq", str(tmp_path / "box"),
         "--kf-stride", "2", "--json", str(out), "--grid", str(tmp_path / "grid.png"), "masks.window=3"],
        capture_output=True, text=True, cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    rows = json.loads(out.read_text())
    assert [x["mask"] for x in rows] == ["semantic", "warp", "fused"]
    assert set(rows[0]) == {"preset", "poses", "mask", "iou", "precision", "recall", "marked", "frames"}
    assert all(x["preset"] == "box" and x["poses"] == "gt" and x["frames"] == 3 for x in rows)
    assert rows[2]["recall"] > 0.9
    assert cv2.imread(str(tmp_path / "grid.png")) is not None
