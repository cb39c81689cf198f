#!/usr/bin/env python
"""Run a semantic-prior provider over a sequence and write the ``precomputed`` mask format.

Writes ``OUT/<colour stem>.png`` (8-bit, 0 = static, 255 = dynamic) for every colour frame of SEQ_DIR
(listed by rgb.txt, else rgb/*.png, else SEQ_DIR/*.png). Use the result with
``masks.semantic.provider=precomputed masks.semantic.format=binary masks.semantic.folder=OUT``.

Examples:
  bash scripts/setup_mediapipe.sh          # once, for --provider mediapipe
  python scripts/precompute_masks.py ~/.cache/dgslam/synthetic/crowd_s0_... --provider mediapipe
  python scripts/precompute_masks.py SEQ --provider precomputed masks.semantic.folder=oneformer \\
      masks.semantic.format=labels masks.semantic.dynamic_labels=[12]   # label maps -> binary masks
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dgslam.config import load_typed  # noqa: E402
from dgslam.masks.config import MasksConfig  # noqa: E402
from dgslam.masks.precompute import precompute_semantic  # noqa: E402
from dgslam.masks.semantic import make_semantic_provider  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("seq_dir", type=Path, help="sequence folder (TUM/BONN layout, or a folder of colour PNGs)")
    ap.add_argument("--provider", required=True, choices=["mediapipe", "synthetic", "precomputed", "none"],
                    help="semantic provider to run (masks.semantic.provider)")
    ap.add_argument("--out", type=Path, default=None, help="output folder (default SEQ_DIR/semantic_<provider>)")
    ap.add_argument("--limit", type=int, default=None, help="only the first N frames")
    ap.add_argument("overrides", nargs="*", metavar="masks.key=value", help="masks config overrides, e.g. masks.semantic.mediapipe_threshold=0.6")
    args = ap.parse_intermixed_args()
    ov = []
    for o in args.overrides:
        if not o.startswith("masks."):
            ap.error(f"override {o!r}: only masks.* keys apply here")
        ov.append(o[len("masks."):])
    cfg = load_typed(MasksConfig, None, ov + [f"semantic.provider={args.provider}"])
    out = args.out or args.seq_dir / f"semantic_{args.provider}"
    if args.provider in ("synthetic", "precomputed"):
        src = (args.seq_dir / ("semantic_mask" if args.provider == "synthetic" else cfg.semantic.folder)).resolve()
        if src == out.resolve():
            ap.error(f"--out {out} is the provider's own input folder")
    prov = make_semantic_provider(cfg.semantic, args.seq_dir)
    written = precompute_semantic(args.seq_dir, prov, out, args.limit)
    print(f"wrote {len(written)} masks to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
