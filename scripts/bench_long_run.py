#!/usr/bin/env python
"""A long run: memory and rate over thousands of frames (issue 14's bound: peak memory set by the config, the rate
of the last 500 frames within 25 % of the first 500).

One `scripts/run_slam.py` process on a synthetic preset generated at a small size (the generator writes 320 x 240
directly, so the run needs no resize), then the table of its ``metrics.json`` trace (a point every
``output.save_every`` frames): frames/s, resident memory, Gaussians and keyframes per window of frames.

Example:
  python scripts/bench_long_run.py --preset crowd --frames 3000 --json output/bench_long_run.json
  python scripts/bench_long_run.py --preset walking_xyz --frames 600 --window 100 --set mapping.keyframes_in_memory=0
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dgslam.sweep.jobs import fmt, run_one, split_sets, synthetic_job  # noqa: E402
from dgslam.utils.io import write_json_atomic  # noqa: E402


def windows(trace: list[list[float]], size: int) -> list[dict]:
    """Per window of ``size`` frames (from the trace's points): frames/s, resident MiB at its end, Gaussians,
    keyframes."""
    pts = [(0, 0.0, None, 0, 0)] + [tuple(p) for p in trace]
    out = []
    edge = size
    prev = pts[0]
    for p in pts[1:]:
        if p[0] >= edge or p is pts[-1]:
            df, dt = p[0] - prev[0], p[1] - prev[1]
            if df > 0:
                out.append({"first": prev[0], "last": p[0], "fps": df / max(dt, 1e-9), "rss_mb": p[2],
                            "gaussians": p[3], "keyframes": p[4]})
            prev = p
            edge = p[0] + size
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="crowd")
    ap.add_argument("--frames", type=int, default=3000)
    ap.add_argument("--size", default="320x240", help="generated image size WxH (default 320x240)")
    ap.add_argument("--window", type=int, default=500, help="frames per table row")
    ap.add_argument("--set", action="append", default=[], metavar="key=value", help="overrides, as bench_slam.py")
    ap.add_argument("--out", type=Path, default=Path("output/bench_long_run"))
    ap.add_argument("--timeout", type=float, default=4 * 3600.0)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    w, h = (int(x) for x in args.size.lower().split("x"))
    slam_sets, gen_sets = split_sets(args.set)
    name, cfg, ov = synthetic_job(args.preset, args.frames, slam_sets + ["data.resize=null", "output.save_every=20"],
                                  gen_sets + [f"sensor.width={w}", f"sensor.height={h}"])
    print(f"[bench_long_run] {name}, {args.frames} frames at {w}x{h} ...", flush=True)
    row = run_one("full", name, cfg, ov, args.out, args.timeout)
    m = json.loads((Path(row["out"]) / "metrics.json").read_text()) if (Path(row["out"]) / "metrics.json").is_file() else {}
    rows = windows(m.get("trace", []), args.window)
    lines = [f"{name}: {m.get('frames')} frames, {m.get('keyframes')} keyframes, {m.get('num_gaussians')} Gaussians, "
             f"peak memory {fmt(m.get('peak_mb'), '.0f')} MiB, {fmt(m.get('fps'), '.2f')} frames/s overall, ATE "
             f"{fmt(None if m.get('ate_rmse_m') is None else m['ate_rmse_m'] * 100, '.2f')} cm, status {m.get('status')}",
             "", "| frames | frames/s | resident MiB (end) | Gaussians | keyframes |", "|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['first']}-{r['last']} | {r['fps']:.2f} | {fmt(r['rss_mb'], '.0f')} | {r['gaussians']} | "
                     f"{r['keyframes']} |")
    if len(rows) >= 2:
        lines.append(f"\nlast / first window rate: {rows[-1]['fps'] / rows[0]['fps']:.2f}")
    print("\n".join(lines))
    if args.json:
        write_json_atomic(args.json, {"run": row, "windows": rows, "metrics": m})
    return 0 if m.get("status") == "done" else 1


if __name__ == "__main__":
    sys.exit(main())
