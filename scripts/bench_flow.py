#!/usr/bin/env python
"""Correspondence accuracy of the front end's flow operators on a real RGB-D sequence.

Ground truth: each 1/8-grid cell's centre back-projected with its block's sensor depth and moved
by the ground-truth relative pose (dgslam.eval.flow). Variants of the classical operator
(and the DROID network with --weights) run side by side on the same frame pairs; the table gives
end-point errors in working-resolution pixels, coverage (weight > 0.5) and time per pair, with the
ratio of each variant's median EPE to the first row's. A synthetic folder (with ``dynamic_mask/``) can be given
as ``--tum``: cells on moving objects are then left out of the EPE and scored by their confidence (``w.dyn``: mean
weight, ``tr.dyn``: fraction trusted; ``w.stat``: mean weight of the static cells).

Example::

    python scripts/bench_flow.py --tum ../shared/data/tum_fr1_rpy_head100 --resize 320 240 --gaps 1,3,6
"""
import argparse
import copy
import json
import sys
from dataclasses import asdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import dgslam  # noqa: E402,F401  (first: it sets OMP_WAIT_POLICY before torch's OpenMP loads)
import torch  # noqa: E402
from tqdm import tqdm  # noqa: E402

from dgslam.config import from_dict  # noqa: E402
from dgslam.data.tum import TUMSequence  # noqa: E402
from dgslam.frontend.config import FrontendConfig  # noqa: E402
from dgslam.eval.flow import evaluate_pairs, spread_pairs  # noqa: E402
from dgslam.frontend.operators import make_update_operator  # noqa: E402
from dgslam.utils.cli import resolve_device  # noqa: E402
from dgslam.utils.io import write_json_atomic  # noqa: E402

DEFAULT_TUM = Path(__file__).resolve().parents[2] / "shared" / "data" / "tum_fr1_rpy_head100"

# name -> frontend.classical overrides (first row = the default config, the ratio reference)
VARIANTS = {
    "classical (default)": {},
    "no induced init": {"init_from_poses": False},
    "half-res flow": {"flow_scale": 0.5},
    "preset fast": {"preset": "fast"},
    "no depth check": {"depth_sigma": 0.0},
}


def parse_value(s: str):
    import yaml

    return yaml.safe_load(s)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tum", type=Path, default=DEFAULT_TUM, help="TUM-layout folder with groundtruth.txt")
    ap.add_argument("--camera", default="", help="TUM camera fr1|fr2|fr3; default: manifest.json, else the name in the path")
    ap.add_argument("--resize", type=int, nargs=2, default=[320, 240], metavar=("W", "H"), help="working resolution")
    ap.add_argument("--no-undistort", action="store_true", help="keep the lens distortion (ground truth then assumes a pinhole)")
    ap.add_argument("--gaps", default="1,3,6", help="frame gaps of the evaluated pairs, comma-separated")
    ap.add_argument("--pairs", type=int, default=8, help="pairs per gap, spread over the sequence")
    ap.add_argument("--init", choices=["zero", "gt", "both"], default="both", help="induced coords the operator starts from")
    ap.add_argument("--variants", default=",".join(VARIANTS), help=f"comma-separated subset of: {', '.join(VARIANTS)}")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="frontend.classical override for every variant")
    ap.add_argument("--weights", default=None, help="also run the DROID network from this droid.pth (or a checkpoint "
                    "of scripts/train_update.py)")
    ap.add_argument("--net-steps", type=int, default=1, help="update calls per pair for the network, on the same induced "
                    "coords (its recurrent iterations without BA; default 1)")
    ap.add_argument("--device", default="cpu", help="torch device (cpu|cuda|auto)")
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    ap.add_argument("--json", type=Path, default=None, help="write the rows as JSON here (atomically)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    device = resolve_device(args.device)

    seq = TUMSequence(args.tum, camera=args.camera or None, resize=args.resize, undistort=not args.no_undistort, gt_interpolate=True)
    gt = seq.ground_truth
    if gt is None:
        raise SystemExit(f"{args.tum}: no groundtruth.txt")
    valid = seq.ground_truth_valid()
    frames = {}
    gaps = [int(g) for g in args.gaps.split(",") if g]
    pairs = spread_pairs(len(seq), gaps, args.pairs, valid)
    for k in tqdm(sorted({k for p in pairs for k in p}), desc="reading frames"):
        frames[k] = seq[k]
    intr = seq.intrinsics
    dynamic = None
    if (args.tum / "dynamic_mask").is_dir():  # a synthetic folder: moving objects scored by their confidence
        from dgslam.masks.evaluate import gt_dynamic_of_frame

        dynamic = {k: gt_dynamic_of_frame(seq, f.name) for k, f in frames.items()}

    base = FrontendConfig()
    for kv in args.set:
        key, _, val = kv.partition("=")
        setattr(base.classical, key, parse_value(val))
    runs = []
    for name in [v.strip() for v in args.variants.split(",") if v.strip()]:
        if name not in VARIANTS:
            raise SystemExit(f"unknown variant {name!r}: choose from {', '.join(VARIANTS)}")
        cfg = copy.deepcopy(base)
        cfg.classical = from_dict(type(cfg.classical), {**asdict(cfg.classical), **VARIANTS[name]})
        runs.append((name, cfg))
    if args.weights:
        cfg = copy.deepcopy(base)
        cfg.weights = args.weights
        runs.append((f"network ({args.net_steps} step{'s' if args.net_steps > 1 else ''})", cfg))

    inits = ["zero", "gt"] if args.init == "both" else [args.init]
    rows = []
    for init in inits:
        for name, cfg in tqdm(runs, desc=f"init={init}"):
            op = make_update_operator(cfg, device)
            steps = args.net_steps if cfg.weights else 1
            acc = evaluate_pairs(op, frames, gt.poses, intr, pairs, init, dynamic=dynamic, steps=steps)
            rows.append({"variant": name, "init": init, **asdict(acc)})

    print(f"\n{args.tum.name} at {args.resize[0]}x{args.resize[1]}, gaps {gaps}, {len(pairs)} pairs (both directions), "
          f"undistort={not args.no_undistort}; EPE in working-res px")  # fmt: skip
    hdr = f"{'init':5s} {'variant':24s} {'cells':>6s} {'cover':>6s} {'EPE med':>8s} {'mean':>7s} {'p90':>7s} {'>3px':>6s} {'untr.med':>8s} {'w-mean':>7s} {'init med':>8s} {'ph.flow':>7s} {'ph.GT':>6s} {'s/pair':>7s} {'ratio':>6s} {'w.stat':>6s} {'w.dyn':>6s} {'tr.dyn':>6s}"
    print(hdr)
    for init in inits:
        sub = [r for r in rows if r["init"] == init]
        ref = sub[0]["epe_median"]
        for r in sub:
            print(
                f"{init:5s} {r['variant']:24s} {r['cells']:6d} {r['coverage']:6.2f} {r['epe_median']:8.3f} {r['epe_mean']:7.3f} "
                f"{r['epe_p90']:7.3f} {r['outliers']:6.3f} {r['epe_untrusted_median']:8.3f} {r['epe_weighted']:7.3f} "
                f"{r['init_epe_median']:8.3f} {r['photo_flow']:7.2f} {r['photo_gt']:6.2f} {r['seconds_per_pair']:7.3f} {r['epe_median'] / ref:6.2f} "
                f"{r['weight_static']:6.3f} {r['weight_dynamic']:6.3f} {r['trusted_dynamic']:6.3f}"
            )
    if args.json:
        write_json_atomic(args.json, rows)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
