#!/usr/bin/env python
"""Quick ablation driver: the SLAM loop in-process on the first N frames of a TUM-layout folder, ATE printed.

Same configuration as `scripts/bench_slam.py --tum` (configs/base.yaml, 320x240 front end, 160x120 map and fine
tracking, no semantic prior), but nothing is written and the trajectory filler's second pass is skipped
(`DGSLAM.finish()` without the frames), so its ATE is not the run_slam.py figure; it is for comparing changes on one
clip. Besides the all-frame ATE it prints the keyframes' ATE at their coarse (front-end, online) and fine poses.

Example (the "Real footage" ablations, docs/benchmarks/real_footage.md):
  python scripts/slam_clip.py ../shared/data/tum_fr1_rpy_head100 --frames 60 tracking.fusion=evidence
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from dgslam.data.cameras import camera_from_name  # noqa: E402
from dgslam.data.loader import load_sequence  # noqa: E402
from dgslam.eval.ate import ate  # noqa: E402
from dgslam.eval.trajectory import Trajectory  # noqa: E402
from dgslam.sweep.jobs import ROOT, TUM_OVERRIDES  # noqa: E402
from dgslam.slam.config import load_slam_config  # noqa: E402
from dgslam.slam.system import DGSLAM  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("folder", type=Path, help="TUM-layout folder with groundtruth.txt")
    ap.add_argument("overrides", nargs="*", help="config overrides key.sub=value")
    ap.add_argument("--frames", type=int, default=60, help="first N frames (default 60)")
    ap.add_argument("--camera", default=None, help="fr1|fr2|fr3|FX,FY,CX,CY (default: from the path)")
    args = ap.parse_intermixed_args(argv)
    cam = args.camera or camera_from_name(args.folder.resolve())
    if cam is None:
        ap.error(f"{args.folder}: cannot tell the camera from the path; pass --camera")
    ov = TUM_OVERRIDES + [f"data.sequence={args.folder.resolve()}", f"data.camera='{cam}'",
                          "masks.semantic.provider=none", f"data.end={args.frames}"] + list(args.overrides)
    cfg = load_slam_config(ROOT / "configs" / "base.yaml", ov)
    torch.manual_seed(cfg.seed)
    seq = load_sequence(cfg.data)
    if seq.ground_truth is None:
        ap.error(f"{args.folder}: no groundtruth.txt")
    slam = DGSLAM(cfg, seq.intrinsics, torch.device("cpu"))
    for frame in seq:
        slam.step(frame)
    res = slam.finish()
    ts = np.asarray(res.timestamps)
    gt = Trajectory(ts, seq.ground_truth.poses)
    line = f"final all-frames ATE {ate(gt, Trajectory(ts, res.poses)).stats['rmse'] * 100:.2f} cm"
    row = dict(zip(slam.keyframe_order(), res.keyframe_indices))  # keyframe index -> its row in the trajectory
    kfs = [k for k in res.keyframes if k.tracking is not None]
    if len(kfs) >= 3:
        idx = [row[k.frame_index] for k in kfs]
        g = Trajectory(ts[idx], seq.ground_truth.poses[idx])
        c = ate(g, Trajectory(ts[idx], np.stack([k.coarse_pose.numpy() for k in kfs]))).stats["rmse"] * 100
        f = ate(g, Trajectory(ts[idx], np.stack([k.tracking.pose_c2w.numpy() for k in kfs]))).stats["rmse"] * 100
        line = f"KF ATE coarse {c:.2f} fine {f:.2f} | " + line
    print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
