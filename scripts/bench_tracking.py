#!/usr/bin/env python
"""Coarse-tracking benchmark: the DROID-style front end vs Open3D RGB-D odometry (colour and hybrid terms) and
Open3D's dense RGB-D SLAM (``open3d_dense``: frame-to-model ICP on a raycast TSDF, dgslam/eval/open3d_dense.py).

Runs, side by side in one process and on the same frames (working resolution --resize, default
320 x 240): the synthetic presets (the front end with ground-truth motion masks passed in as
static masks and with none; Open3D needs none) and every --tum folder (default: the shared
tum_fr1_rpy_head100 when present). Prints SE(3)-aligned ATE RMSE, its ratio to the better
Open3D odometry run, frames per second, the front end's time per frame (flow / BA / other) and the median
relative pose error over consecutive frames (rotation degrees, translation mm).

Example:
    python scripts/bench_tracking.py --presets static,walking_xyz,crowd --json bench.json
    python scripts/bench_tracking.py --presets "" --tum ../shared/data/tum_fr1_rpy_head100 --camera fr1
    python scripts/bench_tracking.py --presets "" --methods frontend,open3d_dense --open3d-dense depth_max=3.0
"""
import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import dgslam  # noqa: E402,F401  (first: it sets OMP_WAIT_POLICY before torch's OpenMP loads)
import torch  # noqa: E402

from dgslam.config import apply_overrides, from_dict  # noqa: E402
from dgslam.eval.frontend_bench import (format_rows, load, run_frontend, run_open3d, run_open3d_dense,  # noqa: E402
                                         tum_camera)
from dgslam.eval.open3d_dense import Open3DDenseConfig  # noqa: E402
from dgslam.frontend.config import FrontendConfig  # noqa: E402
from dgslam.utils.cli import resolve_device  # noqa: E402
from dgslam.utils.io import write_json_atomic  # noqa: E402

SHARED_TUM = Path(__file__).resolve().parents[2] / "shared" / "data" / "tum_fr1_rpy_head100"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--presets", default="static,walking_xyz,crowd", help="comma-separated synthetic presets ('' = none)")
    ap.add_argument("--tum", action="append", default=None, metavar="PATH",
                    help="a TUM-layout folder (repeatable); default: the shared tum_fr1_rpy_head100 if present")
    ap.add_argument("--synthetic-folder", action="append", default=[], metavar="PATH",
                    help="an already generated synthetic sequence folder (with dynamic_mask/), run like a preset")
    ap.add_argument("--no-default-tum", action="store_true", help="without --tum, run no TUM folder")
    ap.add_argument("--camera", default=None, help="camera of the --tum folders: fr1|fr2|fr3|FX,FY,CX,CY (else from the path)")
    ap.add_argument("--set", action="append", default=[], metavar="key=value",
                    help="override passed to the synthetic generator (repeatable), e.g. --set seed=1")
    ap.add_argument("--frontend", action="append", default=[], metavar="key=value",
                    help="front-end config override (repeatable), e.g. --frontend filter_thresh=8")
    ap.add_argument("--open3d-dense", action="append", default=[], metavar="key=value",
                    help="open3d_dense config override (repeatable; dgslam/eval/open3d_dense.py), e.g. depth_max=3.0")
    ap.add_argument("--traj-dir", default=None, metavar="PATH",
                    help="write open3d_dense's trajectories here (TUM format, open3d_dense_<sequence>.txt)")
    ap.add_argument("--seed", type=int, default=0, help="synthetic generator seed")
    ap.add_argument("--frames", type=int, default=-1, help="synthetic: frames to generate (-1 = the preset's count)")
    ap.add_argument("--max-frames", type=int, default=-1, help="track only the first N frames of every sequence (-1 = all)")
    ap.add_argument("--resize", type=int, nargs=2, default=[320, 240], metavar=("W", "H"), help="working resolution")
    ap.add_argument("--no-undistort", action="store_true", help="do not undistort fr1/fr2 images")
    ap.add_argument("--methods", default="frontend,open3d_color,open3d_hybrid",
                    help="comma-separated methods to run: frontend, open3d_color, open3d_hybrid, open3d_dense")
    ap.add_argument("--cache-dir", default="~/.cache/dgslam", help="synthetic sequence cache")
    ap.add_argument("--device", default="cpu", help="cpu|cuda|auto")
    ap.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    ap.add_argument("--json", default=None, help="write rows {method, sequence, masks, ate_rmse_m, fps, frames, rpe_rot_deg_median, "
                    "rpe_trans_m_median} here")
    args = ap.parse_args()

    torch.set_num_threads(args.threads)
    # Open3D's OpenMP threads busy-wait badly on a loaded machine: give them the same budget (before its import)
    os.environ.setdefault("OMP_NUM_THREADS", str(args.threads))
    device = resolve_device(args.device)
    data, src = {}, {}
    apply_overrides(data, src, args.frontend)
    cfg = from_dict(FrontendConfig, data, src, "frontend.")
    data, src = {}, {}
    apply_overrides(data, src, args.open3d_dense)
    dense_cfg = from_dict(Open3DDenseConfig, data, src, "open3d_dense.")
    methods = [m for m in args.methods.split(",") if m]
    unknown = set(methods) - {"frontend", "open3d_color", "open3d_hybrid", "open3d_dense"}
    if unknown:
        ap.error(f"unknown --methods {', '.join(sorted(unknown))}")
    presets = [p for p in args.presets.split(",") if p]
    tums = args.tum if args.tum is not None else ([str(SHARED_TUM)] if SHARED_TUM.is_dir() and not args.no_default_tum else [])

    jobs = []
    for p in presets:
        from dgslam.data.synthetic import ensure_sequence

        folder = ensure_sequence(p, args.seed, args.frames, str(Path(args.cache_dir).expanduser()), args.set)
        jobs.append((Path(folder), p, None, p != "static"))
    for f in args.synthetic_folder:
        path = Path(f)
        jobs.append((path, path.name.split("_s")[0], None, "static" not in path.name))
    for t in tums:
        path = Path(t)
        jobs.append((path, path.name, tum_camera(path, args.camera), False))

    rows = []
    for path, name, cam, masks in jobs:
        seq = load(path, name, cam, tuple(args.resize), not args.no_undistort,
                   args.max_frames, masks)
        if "frontend" in methods:
            if masks:
                rows.append(run_frontend(seq, cfg, device, use_masks=True))
            rows.append(run_frontend(seq, cfg, device, use_masks=False))
        for term in ("color", "hybrid"):
            if f"open3d_{term}" in methods:
                rows.append(run_open3d(seq, term))
        if "open3d_dense" in methods:
            traj = Path(args.traj_dir) / f"open3d_dense_{name}.txt" if args.traj_dir else None
            rows.append(run_open3d_dense(seq, dense_cfg, traj))
        print(format_rows([r for r in rows if r.sequence == name]), flush=True)
        print(flush=True)
    print(f"working resolution {args.resize[0]}x{args.resize[1]}, device {device}, torch threads {args.threads}")
    print(format_rows(rows))
    if args.json:
        write_json_atomic(args.json, [r.json() for r in rows])
    return 0


if __name__ == "__main__":
    sys.exit(main())
