#!/usr/bin/env python
"""Check the gsplat (CUDA) render backend against the pure-torch reference on seeded random scenes.

For each scene it renders with both backends through ``dgslam.render.render_tensors``, then prints the max
absolute differences of colour, expected depth (where accumulated opacity > 0.5) and accumulated opacity,
and the relative differences (``|g_a - g_b| / |g_b|``) of the gradients of a fixed random loss w.r.t.
means, scales, quats, opacities, SH and the pose (a left twist on world_to_camera), with PASS/FAIL per row.

The tolerances are looser than the oracle tests' because gsplat differs from the spec in two documented
places (3-sigma footprint instead of the opacity-aware radius; asymmetric EWA clamp), both of which only
touch faint tails and off-screen Gaussians. Runs in well under a minute on a GPU.

Usage:
    python scripts/check_gsplat.py                         # gsplat vs torch on CUDA
    python scripts/check_gsplat.py --backends cpu,torch --device cpu --scenes 2   # same check, any two backends
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import dgslam  # noqa: E402,F401  (first: it sets OMP_WAIT_POLICY before torch's OpenMP loads)
import torch  # noqa: E402

from dgslam.render.check import SCENE_SIZES, compare_backends, format_report  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--backends", default="gsplat,torch", help="backend under test,reference (default gsplat,torch)")
    ap.add_argument("--device", default="cuda", help="torch device (default cuda)")
    ap.add_argument("--scenes", type=int, default=len(SCENE_SIZES), help=f"number of seeded scenes (max {len(SCENE_SIZES)})")
    ap.add_argument("--seed", type=int, default=0, help="seed of the first scene")
    ap.add_argument("--tol-image", type=float, default=2e-2, help="max abs colour / opacity difference for PASS")
    ap.add_argument("--tol-depth", type=float, default=2e-2, help="max abs expected-depth difference (metres) for PASS")
    ap.add_argument("--tol-grad", type=float, default=5e-2, help="max relative gradient difference for PASS")
    args = ap.parse_args()

    test, ref = (s.strip() for s in args.backends.split(","))
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        print("check_gsplat: no CUDA device visible to torch; run this on a machine with an NVIDIA GPU "
              "(or pass --device cpu --backends cpu,torch to exercise the script on CPU).", file=sys.stderr)
        return 2
    if "gsplat" in (test, ref):
        from dgslam.render.gsplat_backend import gsplat_available

        if not gsplat_available():
            print("check_gsplat: 'import gsplat' failed; install it with pip install '.[cuda]'", file=sys.stderr)
            return 2
        if device.type != "cuda":
            print("check_gsplat: the gsplat backend needs --device cuda", file=sys.stderr)
            return 2
    rows = compare_backends(test, ref, device, n_scenes=min(args.scenes, len(SCENE_SIZES)), seed=args.seed)
    ok, text = format_report(rows, test, ref, args.tol_image, args.tol_depth, args.tol_grad)
    print(text)
    print("PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
