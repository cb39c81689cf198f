#!/usr/bin/env python
"""Run-to-run spread of SLAM variants: each variant on each sequence from several start frames (and, for synthetic
presets, several generator seeds); per (sequence, variant) the ATE's n, mean, min, max, spread (max - min) and
spread / mean (cm), the RPE medians where the rows have them, the mean fps; per pair of variants on a sequence
whether their means differ by more than the larger spread, and the paired comparison (same start and seed).

Each run is a `dgslam run` process (dgslam/sweep/runner.py, one at a time), run folder
--out/VARIANT/SEQUENCE/startN[_seedS]. Sequences as scripts/bench_slam.py builds them (same working resolution);
--starts 0,20 is data.start (a sequence index, after association; the ground truth is sliced with the frames);
--frames N runs N frames from each start (data.end = start + N x data.stride; -1: to the end); a preset is generated
once, with max(starts) + N x data.stride frames, and each start reads its window of it.

Examples:
  python scripts/bench_spread.py --presets walking_xyz,crowd --frames 60 --starts 0,20,40 --seeds 0,1,2 --json spread.json
  python scripts/bench_spread.py --presets "" --tum ../shared/data/tum_fr1_rpy_head100 --camera fr1 \\
      --variants full,coarse_only --starts 0,10,20 --frames -1 --json spread.json
  python scripts/bench_spread.py --presets walking_xyz --variants full --variant wdepth03:tracking.w_depth=0.3

--json rows: {variant, sequence, start, seed (null for TUM), ate_rmse_m, fps, psnr, rpe_trans_m_median,
rpe_rot_deg_median, frames, status, out, wall_s[, error]}, rewritten after every run; --resume skips the
(variant, sequence, start, seed) rows of that file with status done (whatever --set or --frames made them).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dgslam.sweep.jobs import VARIANTS  # noqa: E402
from dgslam.sweep.spread import check_configs, parse_ints, parse_variant, report, run_spread, sequences, spread_tasks  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--presets", default="walking_xyz,crowd",
                    help="comma-separated synthetic presets ('' for none; default walking_xyz,crowd)")
    ap.add_argument("--tum", action="append", default=[], metavar="PATH", help="a TUM-layout folder (repeatable)")
    ap.add_argument("--camera", default=None, help="camera of the --tum folders: fr1|fr2|fr3|FX,FY,CX,CY "
                    "(default: from a freiburg name in the path)")
    ap.add_argument("--variants", default="full,no_masks,coarse_only,fine_only",
                    help=f"comma-separated, of {','.join(VARIANTS)} ('' for none)")
    ap.add_argument("--variant", action="append", default=[], metavar="NAME:key=value,...",
                    help="a further variant: full with these config overrides (repeatable)")
    ap.add_argument("--starts", default="0", help="comma-separated start frames, data.start (default 0)")
    ap.add_argument("--seeds", default="0", help="comma-separated generator seeds of the presets (default 0)")
    ap.add_argument("--frames", type=int, default=60, help="frames per run from its start (-1 = to the end; default 60)")
    ap.add_argument("--set", action="append", default=[], metavar="key=value",
                    help="a SLAM config key (data.*, mapping.*, ...) for every run; any other key goes to the "
                         "synthetic generator (as in bench_slam.py; start, length and seed are the options above)")
    ap.add_argument("--out", type=Path, default=Path("output/bench_spread"), help="where the run folders go")
    ap.add_argument("--timeout", type=float, default=7200.0, help="seconds per run (default 7200)")
    ap.add_argument("--json", type=Path, default=None, help="write the rows as JSON here (after every run)")
    ap.add_argument("--resume", action="store_true", help="skip the runs --json already holds as done")
    ap.add_argument("--threads", type=int, default=None,
                    help="OMP/MKL threads of each run's environment (default: unset, as bench_slam.py)")
    args = ap.parse_args(argv)

    if args.resume and args.json is None:
        ap.error("--resume needs --json")
    if args.frames == 0 or args.frames < -1:
        ap.error("--frames must be > 0 or -1")
    names = [v for v in args.variants.split(",") if v]
    unknown = [v for v in names if v not in VARIANTS]
    if unknown:
        ap.error(f"unknown variants {unknown}; known: {list(VARIANTS)}")
    try:
        variants = {v: list(VARIANTS[v]) for v in names}
        for text in args.variant:
            name, ov = parse_variant(text)
            if name in variants:
                ap.error(f"--variant {name} given twice")
            variants[name] = ov
        starts = parse_ints(args.starts, "--starts")
        seeds = parse_ints(args.seeds, "--seeds")
        seqs = sequences([p for p in args.presets.split(",") if p], args.tum, args.camera, starts, args.frames, args.set)
        if not variants or not seqs:
            ap.error("nothing to run: give --variants/--variant and --presets/--tum")
        tasks = spread_tasks(seqs, variants, starts, seeds, args.frames, args.out, args.timeout, threads=args.threads)
        check_configs(tasks)  # a bad override (ConfigError, a ValueError) stops here, before any run
    except (ValueError, FileNotFoundError) as e:
        ap.error(str(e))
    print(f"[bench_spread] {len(tasks)} runs: {len(seqs)} sequences x {len(variants)} variants x {len(starts)} starts"
          f" (x {len(seeds)} seeds on the presets)", flush=True)
    rows = run_spread(tasks, args.json, resume=args.resume, log=lambda s: print(s, flush=True))
    print(report(rows))
    return 0 if all(r.get("status") == "done" for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
