#!/usr/bin/env python
"""Frames per second against sequence length: the same synthetic preset generated at several lengths, one
`scripts/run_slam.py` process each (as bench_slam.py), with what grows with the run (keyframes, Gaussians, peak
memory, per-stage milliseconds per frame).

Example:
  python scripts/bench_length.py --preset walking_xyz --lengths 60,150,300,600 --json bench_length.json
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dgslam.sweep.jobs import fmt, run_one, split_sets, stage_ms, synthetic_job  # noqa: E402
from dgslam.utils.io import write_json_atomic  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="walking_xyz", help="synthetic preset (default walking_xyz)")
    ap.add_argument("--lengths", default="60,150,300,600", help="comma-separated frame counts")
    ap.add_argument("--set", action="append", default=[], metavar="key=value", help="overrides, as bench_slam.py")
    ap.add_argument("--out", type=Path, default=Path("output/bench_length"), help="where the run folders go")
    ap.add_argument("--timeout", type=float, default=7200.0, help="seconds per run")
    ap.add_argument("--json", type=Path, default=None, help="write the rows as JSON here")
    args = ap.parse_args(argv)
    slam_sets, gen_sets = split_sets(args.set)
    rows = []
    for n in [int(x) for x in args.lengths.split(",") if x]:
        seq, cfg, ov = synthetic_job(args.preset, n, slam_sets, gen_sets)
        print(f"[bench_length] {seq} with {n} frames ...", flush=True)
        row = run_one("full", f"{seq}_{n}", cfg, ov, args.out, args.timeout)
        rows.append(row)
        if args.json:
            write_json_atomic(args.json, rows)
    base = next((r for r in rows if r.get("frames") == 150 and r.get("fps")), None)
    print("| frames | fps | fps / fps(150) | setup s | keyframes | Gaussians | peak MB | ATE (cm) | "
          "front / mask / fine / map (wait) / finish ms per frame |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        ratio = r["fps"] / base["fps"] if (base and r.get("fps")) else None
        ate = None if r.get("ate_rmse_m") is None else 100 * r["ate_rmse_m"]
        print(f"| {fmt(r.get('frames'), 'd')} | {fmt(r.get('fps'), '.2f')} | {fmt(ratio, '.2f')} | "
              f"{fmt(r.get('setup_s'), '.1f')} | {fmt(r.get('keyframes'), 'd')} | {fmt(r.get('num_gaussians'), 'd')} | "
              f"{fmt(r.get('peak_mb'), '.0f')} | {fmt(ate, '.2f')} | {stage_ms(r)} |")
    if args.json:
        write_json_atomic(args.json, rows)
    return 0 if all(r.get("status") == "done" for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
