#!/usr/bin/env python
"""Profile one DG-SLAM run per stage: where the seconds go (flow, BA, masks, fine tracking, mapping and its parts,
I/O), as a table of seconds, milliseconds per frame and share of the run.

The run is made in this process under cProfile (which adds some overhead to Python-heavy code, so shares are more
telling than absolute times); each row is the cumulative time of the functions named in the STAGES table below, so
rows nest (``mapping: optimisation`` is part of ``mapping (all)``) and do not add up to 100 %. cProfile sees one
thread only, so the run is made sequentially in it (``slam.pipelined=false slam.prefetch_frames=0
slam.refill_threads=1`` come before the command line's overrides; the work is the same, see dgslam/slam/worker.py).

Examples:
  python scripts/profile_slam.py configs/synthetic_slam/walking_xyz.yaml data.synthetic_frames=60
  python scripts/profile_slam.py configs/base.yaml data.dataset=tum data.root=/ \\
      data.sequence=../shared/data/tum_fr1_rpy_400_599 data.camera=fr1 data.resize='[320, 240]' \\
      mapping.downscale=2 tracking.downscale=2 masks.semantic.provider=none --json profile.json
"""
from __future__ import annotations

import argparse
import cProfile
import pstats
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dgslam.slam.run import load_run_config, run_from_config  # noqa: E402
from dgslam.utils.cli import add_override_argument  # noqa: E402
from dgslam.utils.io import write_json_atomic  # noqa: E402

# (row, [(file suffix, function name), ...]): a row's time is the largest cumulative time among its entries
# (alternatives that nest), or for the rows in SUMMED the sum of its entries (separate calls)
STAGES: list[tuple[str, list[tuple[str, str]]]] = [
    ("loading frames (I/O, undistortion)", [("dgslam/slam/run.py", "frames_only")]),
    ("front end (all)", [("dgslam/frontend/frontend.py", "track"), ("dgslam/frontend/frontend.py", "complete_keyframe")]),
    ("front end: flow", [("dgslam/frontend/operators/classical.py", "update")]),
    ("front end: flow pairs (optical flow)", [("dgslam/frontend/operators/classical.py", "_flows")]),
    ("front end: BA", [("dgslam/frontend/ba.py", "dense_ba")]),
    ("motion masks", [("dgslam/masks/generator.py", "keyframe_mask")]),
    ("fine tracking", [("dgslam/tracking/fine.py", "track_pixels")]),
    ("fine tracking: fusion", [("dgslam/tracking/hybrid.py", "_fuse")]),
    ("mapping (all)", [("dgslam/mapping/mapper.py", "map_keyframe")]),
    ("mapping: optimisation", [("dgslam/mapping/mapper.py", "_optimise")]),
    ("mapping: trust weights", [("dgslam/mapping/mapper.py", "_trust_weights")]),
    ("mapping: adding", [("dgslam/mapping/mapper.py", "_add")]),
    ("mapping: KD-tree (adding)", [("dgslam/mapping/adding.py", "far_from_existing"),
                                   ("dgslam/mapping/adding.py", "thin_candidates"),
                                   ("dgslam/mapping/adding.py", "knn_scales")]),
    ("mapping: pruning recheck", [("dgslam/mapping/mapper.py", "_recheck")]),
    ("mapping: window choice", [("dgslam/mapping/window.py", "select_window")]),
    ("render forward (all callers)", [("dgslam/render/cpu_kernel.py", "forward")]),
    ("render backward (all callers)", [("dgslam/render/cpu_kernel.py", "backward")]),
    ("mapping loss (L1 + SSIM + depth)", [("dgslam/mapping/losses.py", "mapping_loss")]),
    ("finish (global BA, filler)", [("dgslam/slam/system.py", "finish")]),
    ("outputs (PLY, mesh, images)", [("dgslam/slam/outputs.py", "final")]),
    ("evaluation", [("dgslam/eval/run_eval.py", "evaluate_run")]),
]

SUMMED = {"mapping: KD-tree (adding)", "front end (all)"}


def stage_table(stats: pstats.Stats, frames: int, total: float) -> list[dict]:
    """Rows ``{stage, s, ms_per_frame, share}`` from a profile."""
    cum: dict[tuple[str, str], float] = {}
    for (fname, _, func), (_, _, _, ct, _) in stats.stats.items():
        key = (fname.replace("\\", "/"), func)
        cum[key] = cum.get(key, 0.0) + ct
    rows = []
    for name, entries in STAGES:
        s = 0.0
        for suffix, func in entries:
            s_entry = sum(v for (f, fn), v in cum.items() if fn == func and f.endswith(suffix))
            s = s + s_entry if name in SUMMED else max(s, s_entry)
        rows.append({"stage": name, "s": s, "ms_per_frame": 1000 * s / max(frames, 1), "share": s / max(total, 1e-9)})
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("config", type=Path)
    add_override_argument(ap)
    ap.add_argument("--out", default=None, help="run folder (default: a temporary folder)")
    ap.add_argument("--json", type=Path, default=None, help="write the rows here")
    ap.add_argument("--top", type=int, default=0, help="also print the N functions of largest own time")
    args = ap.parse_intermixed_args(argv)
    out = args.out or tempfile.mkdtemp(prefix="dgslam_profile_")
    cfg = load_run_config(args.config, ["slam.pipelined=false", "slam.prefetch_frames=0", "slam.refill_threads=1",
                                        *args.overrides], (), out)
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    m = run_from_config(cfg, progress=False)
    prof.disable()
    total = time.perf_counter() - t0
    stats = pstats.Stats(prof)
    frames = int(m.get("frames") or 0)
    rows = stage_table(stats, frames, total)
    print(f"profile of {args.config} ({frames} frames, {total:.1f} s under cProfile, run folder {out})")
    print("| stage | s | ms per frame | share of run |")
    print("|---|---|---|---|")
    for r in rows:
        print(f"| {r['stage']} | {r['s']:.1f} | {r['ms_per_frame']:.0f} | {100 * r['share']:.1f} % |")
    if args.top:
        stats.sort_stats("tottime").print_stats(args.top)
    if args.json:
        write_json_atomic(args.json, {"config": str(args.config), "overrides": args.overrides, "frames": frames,
                                      "total_s": total, "rows": rows, "fps": m.get("fps")})
    return 0


if __name__ == "__main__":
    sys.exit(main())
