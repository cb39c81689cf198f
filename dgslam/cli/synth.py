"""Render a synthetic dynamic RGB-D sequence (TUM layout + masks + static cloud/mesh + manifest).

Usage::

    dgslam synth walking_xyz --out data/synthetic/walking_xyz seed=7 num_frames=60
    python scripts/make_synthetic.py configs/synthetic/walking_xyz.yaml --out data/synthetic/walking_xyz seed=7 num_frames=60
"""
import argparse
import sys

import dgslam  # noqa: F401  (first: it sets OMP_WAIT_POLICY before torch's OpenMP loads)
import torch

from dgslam.data.synthetic import generate_sequence, load_preset
from dgslam.utils.cli import add_override_argument


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("preset", help="preset YAML (configs/synthetic/*.yaml) or a preset name such as walking_xyz")
    ap.add_argument("--out", required=True, help="output folder (must be empty or absent unless --overwrite)")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing output folder")
    ap.add_argument("--threads", type=int, default=2, help="torch/numpy-side threads (at most 2 on shared machines)")
    ap.add_argument("--workers", type=int, default=0, help="frame-rendering processes (0 = 2 on a machine with 2+ cores; the files do not depend on it)")
    add_override_argument(ap)
    args = ap.parse_intermixed_args(argv)
    torch.set_num_threads(args.threads)
    cfg = load_preset(args.preset, args.overrides)
    out = generate_sequence(cfg, args.out, overwrite=args.overwrite, workers=args.workers)
    print(f"wrote {cfg.num_frames} frames of preset '{cfg.name}' (seed {cfg.seed}) to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
