#!/usr/bin/env python
"""Write a contact sheet PNG: for a few frames of each synthetic preset, colour | depth | dynamic mask | semantic prior.

Usage::

    python scripts/contact_sheet.py --out output/synthetic_contact_sheet.png            # every preset
    python scripts/contact_sheet.py --presets crowd balloon --frames 3 --out sheet.png seed=3
"""
import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dgslam.data.synthetic import PRESET_DIR  # noqa: E402
from dgslam.data.synthetic.contact_sheet import write_contact_sheet  # noqa: E402
from dgslam.utils.cli import add_override_argument  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--presets", nargs="+", default=None, help="preset names or YAML paths (default: all in configs/synthetic)")
    ap.add_argument("--frames", type=int, default=2, help="frames per preset (evenly spaced)")
    ap.add_argument("--tile-width", type=int, default=320, help="width of one tile, pixels")
    ap.add_argument("--out", default="output/synthetic_contact_sheet.png", help="output PNG")
    add_override_argument(ap)
    args = ap.parse_intermixed_args()
    presets = args.presets or sorted(p.stem for p in PRESET_DIR.glob("*.yaml") if not p.stem.startswith("_"))
    out = write_contact_sheet(args.out, presets, args.frames, args.tile_width, args.overrides)
    print(f"wrote {out} ({len(presets)} presets x {args.frames} frames)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
