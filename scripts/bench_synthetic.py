#!/usr/bin/env python
"""Time the synthetic generator: full sequences (render + sensor + PNG writing) per preset and sensor profile.

Prints one table row per (preset, profile): frames, seconds for the frames (wall, and CPU including the
worker processes), frames/s, the wall time over the first profile's (by default ``ideal``, generator 1.2's
sensor in one process, so the ratio is the realistic sensor's cost against today's), the ratio to the
target of 60 s per 100 frames, and the one-off setup (world, static cloud and mesh).

Usage::

    python scripts/bench_synthetic.py --presets static walking_xyz crowd rpy_fast --frames 100
"""
import argparse
import os
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import dgslam  # noqa: E402,F401  (first: it sets OMP_WAIT_POLICY before torch's OpenMP loads)
import torch  # noqa: E402

from dgslam.data.synthetic import load_preset  # noqa: E402
from dgslam.data.synthetic.generate import write_sequence  # noqa: E402
from dgslam.utils.cli import add_override_argument  # noqa: E402

TARGET_S_PER_100 = 60.0  # issue 3: 100 frames of 640 x 480 in under 60 s


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--presets", nargs="+", default=["static", "walking_xyz", "crowd"], help="preset names or YAML paths")
    ap.add_argument("--frames", type=int, default=100, help="frames per preset")
    ap.add_argument("--threads", type=int, default=2, help="torch threads")
    ap.add_argument("--profiles", default="ideal,realistic", help="comma-separated sensor profiles, each run per preset (the first is the reference of the ratio column)")
    ap.add_argument("--workers", type=int, default=0, help="frame-rendering processes of the realistic runs (0 = default); ideal runs use 1, as generator 1.2 did")
    add_override_argument(ap)
    args = ap.parse_intermixed_args()
    torch.set_num_threads(args.threads)
    profiles = [p for p in args.profiles.split(",") if p]
    rows = []
    for p in args.presets:
        ref = None
        for prof in profiles:
            cfg = load_preset(p, [f"num_frames={args.frames}", f"sensor.profile={prof}"] + list(args.overrides))
            t: dict = {}
            with tempfile.TemporaryDirectory(prefix="bench_synthetic_") as d:
                write_sequence(cfg, Path(d), progress=False, timings=t, workers=1 if prof == "ideal" else args.workers)
            ref = t["frames_wall"] if ref is None else ref
            rows.append((cfg.name, prof, t["workers"], cfg.num_frames, f"{cfg.sensor.width}x{cfg.sensor.height}", t, t["frames_wall"] / ref))
            print(f"  {cfg.name} {prof}: {t['frames_wall']:.1f} s", file=sys.stderr)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"\nload average (1 min) at the end: {load:.1f} on {os.cpu_count()} CPUs\n")
    head = "| preset | profile | workers | frames | size | frames wall s | frames CPU s | frames/s (wall) | wall / first profile | wall / 60 s per 100 | setup wall s |"
    print(head)
    print("|---|---|---:|---:|---|---:|---:|---:|---:|---:|---:|")
    for name, prof, workers, n, size, t, ratio in rows:
        target = TARGET_S_PER_100 * n / 100.0
        print(
            f"| {name} | {prof} | {workers} | {n} | {size} | {t['frames_wall']:.1f} | {t['frames_cpu']:.1f} | {n / t['frames_wall']:.2f} | "
            f"{ratio:.2f} | {t['frames_wall'] / target:.2f} | {t['setup_wall']:.1f} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
