#!/usr/bin/env python
"""Time the front end's two hottest kernels, side by side for two code trees: the window BA's normal equations and
Schur solve (dgslam/frontend/ba.py) and the classical flow's per-pair cell targets (ClassicalUpdate._cells).

The problems are made the same way for every tree: a BA window of ``--edges`` edges over ``--frames`` keyframes on a
30 x 40 grid (320 x 240 working frames: a late window of the 3,000-frame crowd run has 144 edges over ~28 frames),
and the cells of DIS flows between frames of a synthetic sequence (``--sequence``, any folder with rgb/ and depth/,
default: a generated crowd clip). Each tree is imported in its own fresh module state; runs alternate between the
trees and the table gives the median. Outputs of the trees are compared (largest difference of the BA step and of
the cell targets and weights), so a faster kernel that computes something else shows up.

Example (this tree against the commit before it)::

    git worktree add /tmp/dgslam_prev HEAD~1
    python scripts/bench_frontend_ops.py --tree /tmp/dgslam_prev --threads 1
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _fresh_import(root: Path):
    """Import dgslam from ``root`` in a clean module state; returns the modules this benchmark uses."""
    for k in [k for k in sys.modules if k == "dgslam" or k.startswith("dgslam.")]:
        del sys.modules[k]
    sys.path.insert(0, str(root))
    try:
        from dgslam.frontend import ba, config
        try:
            from dgslam.frontend.operators import classical
        except ImportError:  # a checkout from before dgslam/frontend/operators/
            from dgslam.frontend import classical
        from dgslam.geometry import camera, se3
    finally:
        sys.path.pop(0)
    return {"ba": ba, "classical": classical, "config": config, "camera": camera, "se3": se3}


def _ba_problem(m, torch, edges: int, frames: int, seed: int):
    g = torch.Generator().manual_seed(seed)
    h, w = 30, 40
    intr = m["camera"].Intrinsics(fx=30.0, fy=30.0, cx=19.5, cy=14.5, width=w, height=h)
    poses = m["se3"].se3_exp(torch.randn(frames, 6, generator=g, dtype=torch.float64) * 0.02)
    disps = 0.3 + 0.1 * torch.rand(frames, h, w, generator=g, dtype=torch.float64)
    ii = torch.randint(0, frames, (edges,), generator=g)
    jj = (ii + torch.randint(1, 6, (edges,), generator=g)) % frames
    grid = torch.stack(torch.meshgrid(torch.arange(w, dtype=torch.float64), torch.arange(h, dtype=torch.float64),
                                      indexing="xy"), -1)
    target = grid[None].expand(edges, h, w, 2) + 0.3 * torch.randn(edges, h, w, 2, generator=g, dtype=torch.float64)
    weight = torch.rand(edges, h, w, 2, generator=g, dtype=torch.float64)
    fixed = torch.zeros(frames, dtype=torch.bool)
    fixed[0] = True
    return poses, disps, intr, ii, jj, target, weight, fixed, m["ba"].BAParams(prior_weight=0.0)


def _frames(folder: Path, count: int, stride: int):
    import cv2
    import torch

    rgb = sorted((folder / "rgb").glob("*.png"))
    dep = sorted((folder / "depth").glob("*.png"))
    if len(rgb) < count * stride or len(dep) != len(rgb):
        raise SystemExit(f"{folder}: need {count * stride} frames with rgb/ and depth/, found {len(rgb)} / {len(dep)}")
    imgs, depths = [], []
    for k in range(count):
        im = cv2.imread(str(rgb[k * stride]), cv2.IMREAD_COLOR)
        d = cv2.imread(str(dep[k * stride]), cv2.IMREAD_UNCHANGED)
        if im is None or d is None:
            raise SystemExit(f"{folder}: unreadable frame {rgb[k * stride].name}")
        im = cv2.resize(im, (320, 240), interpolation=cv2.INTER_AREA)[:, :, ::-1]
        d = cv2.resize(d, (320, 240), interpolation=cv2.INTER_NEAREST).astype(np.float32) / 5000.0
        imgs.append(torch.from_numpy(im.copy()).permute(2, 0, 1).float() / 255.0)
        depths.append(torch.from_numpy(d))
    return imgs, depths


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tree", action="append", default=[], help="another checkout's root to time beside this one "
                    "(repeatable)")
    ap.add_argument("--edges", type=int, default=144, help="edges of the BA window")
    ap.add_argument("--frames", type=int, default=28, help="keyframes of the BA window")
    ap.add_argument("--sequence", type=Path, default=None, help="folder with rgb/ and depth/ (default: a generated "
                    "crowd clip at 320 x 240)")
    ap.add_argument("--repeats", type=int, default=7, help="timed calls per kernel and tree")
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads (the SLAM loop's tracking thread has 1)")
    args = ap.parse_args()

    import torch

    torch.set_num_threads(args.threads)
    trees = [ROOT] + [Path(t).resolve() for t in args.tree]
    for t in trees[1:]:
        if not (t / "dgslam" / "frontend" / "ba.py").is_file():
            raise SystemExit(f"--tree {t}: no dgslam/frontend/ba.py there")
    seq = args.sequence
    if seq is None:
        sys.path.insert(0, str(ROOT))
        from dgslam.data.synthetic import cache

        seq = Path(cache.ensure_sequence("crowd", seed=0, num_frames=40, overrides=["sensor.width=320", "sensor.height=240"]))
        sys.path.pop(0)
    imgs, depths = _frames(seq, count=4, stride=6)

    mods = [_fresh_import(t) for t in trees]
    probs = [_ba_problem(m, torch, args.edges, args.frames, seed=0) for m in mods]
    ops = []
    for m in mods:
        op = m["classical"].ClassicalUpdate(m["config"].FrontendConfig(), torch.device("cpu"))
        for k, (im, d) in enumerate(zip(imgs, depths)):
            op.add_frame(k, im, d)
        ops.append(op)
    fa, fb = ops[0]._frames[0], ops[0]._frames[2]
    f_ab = torch.from_numpy(ops[0]._flow(fa["u8"], fb["u8"], None)).permute(2, 0, 1).contiguous()
    f_ba = torch.from_numpy(ops[0]._flow(fb["u8"], fa["u8"], None)).permute(2, 0, 1).contiguous()

    times = {k: [[] for _ in trees] for k in ("assemble", "schur_solve", "_cells")}
    outs = [{} for _ in trees]
    for _ in range(args.repeats + 1):  # the first round warms up and is not counted
        for t, (m, prob, op) in enumerate(zip(mods, probs, ops)):
            s = time.perf_counter()
            eq = m["ba"].assemble(*prob)[0]
            s1 = time.perf_counter()
            dx, dz = m["ba"].schur_solve(eq, 1e-4, 0.1)
            s2 = time.perf_counter()
            cells = op._cells(0, 2, f_ab, f_ba)
            s3 = time.perf_counter()
            for k, dt in (("assemble", s1 - s), ("schur_solve", s2 - s1), ("_cells", s3 - s2)):
                times[k][t].append(dt * 1e3)
            outs[t] = {"dx": dx, "dz": dz, **cells}
    name = ["this tree"] + [str(t) for t in trees[1:]]
    print(f"BA window: {args.edges} edges, {args.frames} frames, 30 x 40 cells; _cells: one pair of {seq.name} at "
          f"320 x 240; {args.threads} thread(s), median of {args.repeats}")
    print("| kernel | " + " | ".join(name) + " | " + " | ".join(f"{n} / this" for n in name[1:]) + " |")
    print("|---|" + "---|" * (2 * len(trees) - 1))
    for k, per in times.items():
        med = [statistics.median(v[1:]) for v in per]
        print(f"| {k} | " + " | ".join(f"{x:.1f} ms" for x in med) + " | "
              + " | ".join(f"{x / med[0]:.2f}" for x in med[1:]) + " |")
    for t in range(1, len(trees)):
        diff = {k: float((outs[0][k].double() - outs[t][k].double()).abs().max()) for k in ("dx", "dz", "target", "weight")}
        print(f"largest difference, this tree vs {name[t]}: " + ", ".join(f"{k} {v:.2e}" for k, v in diff.items()))


if __name__ == "__main__":
    main()
