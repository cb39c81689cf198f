#!/usr/bin/env python
"""Render benchmark: the whole render (EWA projection + SH colour + rasterize) per backend, side by side.

Scene (fixed seed): N random Gaussians whose centres are spread uniformly over the image at camera depth
1.5-4.5 m (identity pose), per-axis scales uniform in 1-5 cm, random rotations, opacities uniform in 0.05-0.95,
SH degree 3; TUM fr3 intrinsics (fx 535.4, fy 539.2, cx 320.1, cy 247.6 at 640x480) scaled to each resolution.

Timing: per (backend, size) one forward is run to warm up, then ``--repeats`` times; ``fwd_ms`` is the median
wall time of ``render_tensors`` (inputs require grad), ``fwd_bwd_ms`` the median of render + ``loss.backward()``
with loss = sum(color) + sum(depth) + sum(alpha), gradients to every Gaussian parameter.

Memory: every (backend, size) row runs in its own subprocess; ``peak_mb`` is that process's peak resident set
(``resource.getrusage(RUSAGE_SELF).ru_maxrss`` at the end) -- the total, including the Python interpreter, torch and
the scene (about 300-400 MB before anything is rendered); the table also prints the part added by rendering
(peak minus the peak measured just before the first render).

Threads: every row uses ``--threads`` torch / OpenMP threads. The children run with ``OMP_WAIT_POLICY=passive``
by default (``--omp-wait-policy``; ``inherit`` leaves the environment as it is, ``unset`` in the rows when it has
none). On these shared 2-core machines other processes keep the cores busy, and libgomp's default spin-then-sleep
wait at the end of every parallel region then costs about a scheduler time slice per region: measured 2026-12-15 at
load 5-7, 20k Gaussians at 320x240, fwd+bwd: torch about 19 s unset vs 5-6 s passive, cpu about 1.3-1.5 s unset vs
0.13 s passive. ``active`` (spin forever) is worse still (a cpu row did not finish in 8 minutes). Both backends get
the same policy; each JSON row records it (``omp_wait_policy``) together with the 1-minute load average when the
row started (``load1``).

Example::

    python scripts/bench_render.py --backends torch,cpu --sizes 20000x320x240 --json /tmp/bench.json
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

DEFAULT_SIZES = [f"{n}x{w}x{h}" for n in (5000, 20000, 50000) for (w, h) in ((160, 120), (320, 240), (640, 480))]
FR3 = dict(fx=535.4, fy=539.2, cx=320.1, cy=247.6, width=640, height=480)


def parse_size(s: str) -> tuple[int, int, int]:
    try:
        n, w, h = (int(x) for x in s.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size {s!r} must look like NxWxH, e.g. 20000x320x240") from None
    return n, w, h


def make_scene(n: int, width: int, height: int, seed: int = 0):
    """The benchmark scene (see the module docstring): activated tensors + intrinsics + identity T_cw."""
    import torch

    from dgslam.geometry.camera import Intrinsics

    intr = Intrinsics(**FR3).scaled(width, height)
    g = torch.Generator().manual_seed(seed)
    u = torch.rand(n, generator=g) * width - 0.5
    v = torch.rand(n, generator=g) * height - 0.5
    z = 1.5 + 3.0 * torch.rand(n, generator=g)
    means = torch.stack([(u - intr.cx) / intr.fx * z, (v - intr.cy) / intr.fy * z, z], 1)
    scales = 0.01 + 0.04 * torch.rand(n, 3, generator=g)
    quats = torch.randn(n, 4, generator=g)
    quats = quats / quats.norm(dim=1, keepdim=True)
    opacities = 0.05 + 0.9 * torch.rand(n, generator=g)
    sh = 0.1 * torch.randn(n, 16, 3, generator=g)
    sh[:, 0] = (torch.rand(n, 3, generator=g) - 0.5) / 0.28209479177387814
    return dict(means=means, quats=quats, scales=scales, opacities=opacities, sh=sh), intr, torch.eye(4)


def run_row(backend: str, n: int, width: int, height: int, repeats: int, threads: int) -> dict:
    """Time one (backend, size) in this process; returns the JSON row plus diagnostics."""
    import torch

    from dgslam.render.rasterize import num_pairs
    from dgslam.render.render import render_tensors

    torch.set_num_threads(threads)
    params, intr, T_cw = make_scene(n, width, height)
    if backend == "cpu":
        from dgslam.render.cpu_kernel import cpu_kernel_available

        if not cpu_kernel_available():
            raise RuntimeError("cpu kernel unavailable")
    leaves = {k: v.clone().requires_grad_(True) for k, v in params.items()}

    def fwd():
        return render_tensors(**leaves, camera=intr, world_to_camera=T_cw, backend=backend)

    def fwd_bwd():
        out = fwd()
        (out.color.sum() + out.depth.sum() + out.alpha.sum()).backward()
        for t in leaves.values():
            t.grad = None
        return out

    base_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    with torch.no_grad():
        out = fwd()  # warm-up (first call also loads the kernel; a forward keeps the slow torch rows affordable)
    with torch.no_grad():
        from dgslam.render.projection import project_gaussians

        proj = project_gaussians(leaves["means"], leaves["quats"], leaves["scales"], leaves["opacities"], T_cw, intr,
                                 0.01)
        pairs = num_pairs(proj.means2d, proj.radii, width, height)
        r = proj.radii[proj.radii > 0].double()
        square_pairs = int(((2 * r + 1) ** 2).sum())
    t_f, t_fb = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fwd()
        t_f.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        fwd_bwd()
        t_fb.append(time.perf_counter() - t0)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return dict(
        backend=out.backend, n=n, width=width, height=height,
        fwd_ms=1e3 * statistics.median(t_f), fwd_bwd_ms=1e3 * statistics.median(t_fb), peak_mb=peak,
        _render_mb=peak - base_rss, _tile_pairs=pairs, _square_pairs=square_pairs,
        _visible=int((proj.radii > 0).sum()),
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--backends", default="torch,cpu", help="comma-separated backends (torch, cpu)")
    ap.add_argument("--sizes", default=",".join(DEFAULT_SIZES), help="comma-separated NxWxH (Gaussians x pixels)")
    ap.add_argument("--repeats", type=int, default=3, help="timed repeats per row (median reported)")
    ap.add_argument("--threads", type=int, default=2, help="torch / OpenMP threads")
    ap.add_argument("--json", default=None, help="write the rows to this JSON file (atomically)")
    ap.add_argument("--omp-wait-policy", default="passive", choices=("passive", "active", "inherit"),
                    help="OMP_WAIT_POLICY for the per-row subprocesses (default passive; see the module docstring)")
    ap.add_argument("--_child", default=None, help=argparse.SUPPRESS)  # internal: one row in a subprocess
    args = ap.parse_args(argv)

    if args._child:
        backend, size = args._child.split(":")
        row = run_row(backend, *parse_size(size), repeats=args.repeats, threads=args.threads)
        print("ROW " + json.dumps(row))
        return 0

    backends = [b.strip() for b in args.backends.split(",") if b.strip()]
    for b in backends:
        if b not in ("torch", "cpu"):
            ap.error(f"unknown backend {b!r} (choose from torch, cpu)")
    sizes = [parse_size(s) for s in args.sizes.split(",") if s.strip()]
    if "cpu" in backends:
        from dgslam.render.cpu_kernel import cpu_kernel_available

        if not cpu_kernel_available():
            print("note: cpu kernel unavailable (see warning above); its rows are skipped", file=sys.stderr)
            backends = [b for b in backends if b != "cpu"]

    from tqdm import tqdm

    rows, diag = [], {}
    jobs = [(s, b) for s in sizes for b in backends]
    for (n, w, h), b in tqdm(jobs, desc="bench_render", unit="row"):
        cmd = [sys.executable, str(Path(__file__).resolve()), "--_child", f"{b}:{n}x{w}x{h}",
               "--repeats", str(args.repeats), "--threads", str(args.threads)]
        env = dict(os.environ)
        if args.omp_wait_policy != "inherit":
            env["OMP_WAIT_POLICY"] = args.omp_wait_policy
        load1 = os.getloadavg()[0]
        res = subprocess.run(cmd, capture_output=True, text=True, env=env)
        line = [ln for ln in res.stdout.splitlines() if ln.startswith("ROW ")]
        if res.returncode != 0 or not line:
            print(f"row {b} {n}x{w}x{h} failed:\n{res.stderr[-2000:]}", file=sys.stderr)
            continue
        row = json.loads(line[0][4:])
        if row["backend"] != b:
            print(f"warning: asked for {b}, rendered with {row['backend']}", file=sys.stderr)
        diag[(b, n, w, h)] = {k: row.pop(k) for k in list(row) if k.startswith("_")}
        row["backend"] = b
        row["omp_wait_policy"] = env.get("OMP_WAIT_POLICY", "unset")
        row["load1"] = round(load1, 2)
        rows.append(row)
        tqdm.write(f"{b:>6} {n}x{w}x{h}: fwd {row['fwd_ms']:.1f} ms, fwd+bwd {row['fwd_bwd_ms']:.1f} ms, "
                   f"peak {row['peak_mb']:.0f} MB, load {load1:.1f}")
        if args.json:  # partial results survive an interrupted run
            from dgslam.utils.io import write_json_atomic

            write_json_atomic(args.json, rows)

    hdr = (f"{'N':>6} {'W x H':>9} {'backend':>7} {'fwd ms':>9} {'fwd+bwd ms':>11} {'peak MB':>8} "
           f"{'render MB':>9} {'tile pairs':>11} {'sq pairs':>10} {'fwd x':>6} {'f+b x':>6}")
    print(hdr)
    print("-" * len(hdr))
    by = {(r["backend"], r["n"], r["width"], r["height"]): r for r in rows}
    for (n, w, h) in sizes:
        for b in backends:
            r = by.get((b, n, w, h))
            if r is None:
                continue
            d = diag[(b, n, w, h)]
            ref = by.get(("torch", n, w, h))
            sf = f"{ref['fwd_ms'] / r['fwd_ms']:6.1f}" if ref and b != "torch" else f"{'':>6}"
            sb = f"{ref['fwd_bwd_ms'] / r['fwd_bwd_ms']:6.1f}" if ref and b != "torch" else f"{'':>6}"
            print(f"{n:>6} {f'{w}x{h}':>9} {b:>7} {r['fwd_ms']:9.1f} {r['fwd_bwd_ms']:11.1f} {r['peak_mb']:8.0f} "
                  f"{d['_render_mb']:9.0f} {d['_tile_pairs']:11d} {d['_square_pairs']:10d} {sf} {sb}")
    print("fwd x / f+b x: speed-up of the backend over torch in this run (same scene, same machine state).")
    print(f"OMP_WAIT_POLICY={rows[0]['omp_wait_policy'] if rows else '-'}, threads {args.threads}, "
          f"repeats {args.repeats}; load1 per row: " + ", ".join(f"{r['load1']:.1f}" for r in rows))
    if args.json:
        from dgslam.utils.io import write_json_atomic

        write_json_atomic(args.json, rows)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
