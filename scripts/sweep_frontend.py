#!/usr/bin/env python
"""Score the front end on one TUM-layout folder for one set of front-end overrides: ATE over every frame and over
the keyframes alone, and the largest error per block of 10 frames (where a run goes wrong).

A lighter companion of ``scripts/bench_tracking.py`` (no Open3D, no synthetic presets) for setting sweeps.

Example:
    python scripts/sweep_frontend.py ../shared/data/tum_fr1_rpy_head100 depth_prior_weight=100 iters1=3
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import dgslam  # noqa: E402,F401  (first: it sets OMP_WAIT_POLICY before torch's OpenMP loads)
import numpy as np  # noqa: E402
import torch  # noqa: E402

from dgslam.config import ConfigError, load_typed  # noqa: E402
from dgslam.eval.ate import ate  # noqa: E402
from dgslam.eval.trajectory import Trajectory  # noqa: E402
from dgslam.eval.frontend_bench import load, track_sequence, tum_camera  # noqa: E402
from dgslam.frontend.config import FrontendConfig  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("folder", type=Path, help="TUM-layout folder with groundtruth.txt")
    ap.add_argument("overrides", nargs="*", help="front-end config overrides key=value (keys of the frontend section)")
    ap.add_argument("--camera", default=None, help="fr1|fr2|fr3|FX,FY,CX,CY (default: from the path)")
    ap.add_argument("--resize", type=int, nargs=2, default=[320, 240], metavar=("W", "H"))
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    try:
        cfg = load_typed(FrontendConfig, None, args.overrides)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    seq = load(args.folder, args.folder.name, tum_camera(args.folder, args.camera), tuple(args.resize), True, -1, False)
    fe, poses, dt = track_sequence(seq, cfg, torch.device("cpu"), use_masks=False, progress=False)
    ts = np.array([f.timestamp for f in seq.frames])
    res = ate(seq.gt, Trajectory(ts, poses), align="se3")
    kfs = fe.all_keyframe_ids()
    rk = ate(seq.gt, Trajectory(ts[kfs], poses[kfs]), align="se3")
    e = np.asarray(res.errors) * 100
    print(f"overrides {args.overrides}: ATE all frames {100 * res.stats['rmse']:.2f} cm, keyframes only "
          f"{100 * rk.stats['rmse']:.2f} cm, {len(kfs)} keyframes, {dt:.1f} s")
    print("largest error per 10 frames (cm):", [round(float(e[i:i + 10].max()), 1) for i in range(0, len(e), 10)])
    return 0


if __name__ == "__main__":
    sys.exit(main())
