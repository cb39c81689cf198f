#!/usr/bin/env python
"""Benchmark DG-SLAM variants side by side (full, no_masks, coarse_only, fine_only) on synthetic presets and TUM folders.

Each run is a separate `dgslam run` process (the grid runner of dgslam/sweep, one run at a time) (so peak memory is per run); its run folder is kept under
--out. Rows: {variant, sequence, ate_rmse_m, acc_cm, comp_cm, comp_ratio, psnr, fps, setup_s, peak_mb, frames,
keyframes, timing_s, tracking} (fps: frames over the seconds of the loop and the final stage, one-time costs
excluded; those, loading or generating the sequence and loading or building the renderer, are setup_s) (recon fields null without ground-truth geometry; timing_s: seconds per stage, shown in the
table as milliseconds per frame). Working resolution: front end 320x240, map and fine tracking 160x120. TUM folders
take configs/base.yaml, so distorted cameras (fr1/fr2) are undistorted (data.undistort, the default).

Examples:
  python scripts/bench_slam.py --presets walking_xyz,crowd --frames 60 --json bench_slam.json
  python scripts/bench_slam.py --presets static --tum ../shared/data/tum_fr1_rpy_head100 --variants full,coarse_only

--set key=value: a SLAM config key (data.*, mapping.*, ...) applies to every run; seed=N is the generator's seed;
any other key goes to the synthetic generator (e.g. sensor.depth_noise=0).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dgslam.sweep.jobs import VARIANTS, bench_task, split_sets, synthetic_job, table, tum_job  # noqa: E402
from dgslam.sweep.runner import run_tasks  # noqa: E402
from dgslam.utils.io import write_json_atomic  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--presets", default="static,walking_xyz,balloon,crowd",
                    help="comma-separated synthetic presets ('' for none; default static,walking_xyz,balloon,crowd)")
    ap.add_argument("--tum", action="append", default=[], metavar="PATH", help="a TUM-layout folder (repeatable)")
    ap.add_argument("--camera", default=None, help="camera of the --tum folders: fr1|fr2|fr3|FX,FY,CX,CY "
                    "(default: from a freiburg name in the path)")
    ap.add_argument("--variants", default="full,no_masks,coarse_only,fine_only",
                    help=f"comma-separated, of {','.join(VARIANTS)}")
    ap.add_argument("--frames", type=int, default=60, help="frames per sequence (-1 = all; default 60)")
    ap.add_argument("--set", action="append", default=[], metavar="key=value", help="overrides (see above)")
    ap.add_argument("--out", type=Path, default=Path("output/bench_slam"), help="where the run folders go")
    ap.add_argument("--timeout", type=float, default=7200.0, help="seconds per run (default 7200)")
    ap.add_argument("--json", type=Path, default=None, help="write the rows as JSON here")
    ap.add_argument("--threads", type=int, default=None,
                    help="OMP/MKL threads of each run's environment (default: unset; the run's slam.tracking_threads "
                         "and slam.mapping_threads decide, dgslam/utils/threads.py)")
    args = ap.parse_args(argv)

    variants = [v for v in args.variants.split(",") if v]
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        ap.error(f"unknown variants {unknown}; known: {list(VARIANTS)}")
    slam_sets, gen_sets = split_sets(args.set)
    jobs = [synthetic_job(p, args.frames, slam_sets, gen_sets) for p in args.presets.split(",") if p]
    jobs += [tum_job(t, args.camera, args.frames, slam_sets) for t in args.tum]
    tasks = [bench_task(v, seq, cfg, ov, args.out, args.timeout, threads=args.threads) for seq, cfg, ov in jobs
             for v in variants]
    rows: list[dict] = []

    def on_row(row: dict) -> None:  # one run at a time (the grid runner, local backend: timings not shared)
        rows.append(row)
        if row.get("status") != "done":
            print(f"[bench_slam]   FAILED {row['variant']} on {row['sequence']}: {row.get('error', '')[-500:]}", flush=True)
        if args.json:
            write_json_atomic(args.json, rows)

    run_tasks(tasks, backend="local", skip_finished=False, on_row=on_row)
    print(table(rows))
    if args.json:
        write_json_atomic(args.json, rows)
    return 0 if all(r.get("status") == "done" for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
