#!/usr/bin/env python
"""Time the 3D half of rendering (EWA projection + SH colours, forward and forward+backward) beside a full render.

Uses the benchmark scene of ``dgslam.render.check`` (random Gaussians 1.5-4.5 m away covering the image) and
prints, per N and torch thread count, the median times and the projection's share of a full render with the
given backend. Interleaves the measurements so that machine noise hits both columns alike.

Usage: python scripts/bench_projection.py [--sizes 5000,20000,50000] [--threads 1,2] [--backend cpu] [--repeats 5]
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import dgslam  # noqa: E402,F401  (first: it sets OMP_WAIT_POLICY before torch's OpenMP loads)
import torch  # noqa: E402

from dgslam.gaussians.sh import sh_to_color  # noqa: E402
from dgslam.render.check import check_scene  # noqa: E402
from dgslam.render.projection import camera_center, project_gaussians  # noqa: E402
from dgslam.render.render import render_tensors  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="5000,20000,50000", help="comma-separated numbers of Gaussians")
    ap.add_argument("--width", type=int, default=320, help="image width (pixels)")
    ap.add_argument("--height", type=int, default=240, help="image height (pixels)")
    ap.add_argument("--threads", default="1,2", help="comma-separated torch thread counts")
    ap.add_argument("--backend", default="cpu", help="rasterizer backend of the full render (torch|cpu)")
    ap.add_argument("--repeats", type=int, default=5, help="timed repetitions per cell (median reported)")
    args = ap.parse_args()
    dev = torch.device("cpu")
    print(f"{'N':>7} {'thr':>4} {'proj+SH fwd ms':>15} {'proj+SH f+b ms':>15} {'render f+b ms':>14} {'share':>6}")
    for n in (int(s) for s in args.sizes.split(",")):
        scene, cam, T_cw, bg = check_scene(n, args.width, args.height, 0, dev)
        leaves = {k: v.clone().requires_grad_(True) for k, v in scene.items()}
        xi_T = T_cw.clone().requires_grad_(True)

        def proj(backward: bool):
            p = project_gaussians(leaves["means"], leaves["quats"], leaves["scales"], leaves["opacities"], xi_T, cam)
            d = torch.nn.functional.normalize(leaves["means"] - camera_center(xi_T), dim=-1)
            c = sh_to_color(leaves["sh"], d, 3)
            if backward:
                (p.means2d.sum() + p.conics.sum() + p.depths.sum() + c.sum()).backward()

        def full():
            out = render_tensors(**leaves, camera=cam, world_to_camera=xi_T, background=bg, backend=args.backend)
            (out.color.sum() + out.depth.sum()).backward()

        for th in (int(s) for s in args.threads.split(",")):
            torch.set_num_threads(th)
            full()  # warm-up (kernel build / load)
            t = {"f": [], "fb": [], "r": []}
            for _ in range(args.repeats):
                for key, fn in (("f", lambda: proj(False)), ("fb", lambda: proj(True)), ("r", full)):
                    t0 = time.perf_counter()
                    fn()
                    t[key].append(1e3 * (time.perf_counter() - t0))
            m = {k: statistics.median(v) for k, v in t.items()}
            print(f"{n:>7} {th:>4} {m['f']:>15.1f} {m['fb']:>15.1f} {m['r']:>14.1f} {m['fb'] / m['r']:>6.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
