#!/usr/bin/env python
"""Real and synthetic RGB-D folders side by side on the same sensor statistics (dgslam.eval.realism).

Each --real / --synthetic folder (TUM layout, optional manifest.json) is measured by one code path
and printed as one row of a markdown table; --json writes the rows as a JSON list (NaN as null).
--frames N uses the FIRST N associated frames of each folder (consecutive, so the frame-to-frame
statistics stay frame-to-frame); the flow pairs are spread over those N. --camera applies to the
--real folders only; synthetic folders take their manifest's intrinsics.

Example::

    python scripts/realism_report.py --real ../shared/data/tum_fr1_rpy_head100 \\
        --synthetic /tmp/syn_static --frames 100 --json /tmp/realism.json
"""
import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import dgslam  # noqa: E402,F401  (first: it sets OMP_WAIT_POLICY before torch's OpenMP loads)
import cv2  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from tqdm import tqdm  # noqa: E402

from dgslam.eval import realism  # noqa: E402
from dgslam.eval.realism import RealismOptions, format_markdown, json_safe, measure_sequence  # noqa: E402
from dgslam.utils.cli import resolve_device  # noqa: E402
from dgslam.utils.io import write_json_atomic  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, epilog="Statistics (dgslam/eval/realism.py):\n\n" + realism.__doc__.split("\n\n", 1)[1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )  # fmt: skip
    ap.add_argument("--real", type=Path, action="append", default=[], metavar="DIR", help="a real TUM-layout folder (repeatable)")
    ap.add_argument("--synthetic", type=Path, action="append", default=[], metavar="DIR", help="a synthetic TUM-layout folder (repeatable)")
    ap.add_argument("--json", type=Path, default=None, metavar="OUT", help="write the rows as a JSON list here (atomically)")
    ap.add_argument("--frames", type=int, default=0, metavar="N", help="use the first N frames of each folder (default 0 = all)")
    ap.add_argument("--pairs", type=int, default=16, help="gap-1 flow pairs per folder, spread over its frames (default 16)")
    ap.add_argument("--resize", type=int, nargs=2, default=[320, 240], metavar=("W", "H"), help="working resolution of the flow statistics (default 320 240)")
    ap.add_argument("--camera", default="", help="camera of the --real folders: fr1|fr2|fr3 or FX,FY,CX,CY; default: manifest.json, else the name in the path")
    ap.add_argument("--no-undistort", action="store_true", help="do not undistort fr1/fr2 frames for the flow statistics")
    ap.add_argument("--device", default="cpu", help="torch device of the flow operator (cpu|cuda|auto)")
    ap.add_argument("--threads", type=int, default=1, help="torch and OpenCV CPU threads (default 1)")
    ap.add_argument("--sheet", type=Path, default=None, metavar="IMG", help="also write a picture: three frames (colour, depth) of every folder, one row each")
    args = ap.parse_args()
    folders = [(p, "real") for p in args.real] + [(p, "synthetic") for p in args.synthetic]
    if not folders:
        ap.error("give at least one --real or --synthetic folder")
    if args.frames < 0 or args.pairs < 1:
        ap.error("--frames must be >= 0 and --pairs >= 1")
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    base = RealismOptions(
        frames=args.frames, pairs=args.pairs, resize=tuple(args.resize), undistort=not args.no_undistort,
        device=str(resolve_device(args.device)),
    )  # fmt: skip

    rows, t_all = [], time.perf_counter()
    for path, kind in folders:
        opts = replace(base, camera=args.camera if kind == "real" else "")
        t0 = time.perf_counter()
        bars: dict[str, tqdm] = {}

        def progress(stage: str, done: int, total: int) -> None:
            if stage not in bars:
                bars[stage] = tqdm(desc=f"{path.name}: {stage}", total=total, leave=False)
            bars[stage].update(done - bars[stage].n)

        try:
            rows.append(measure_sequence(path, kind, opts, progress))
        finally:
            for bar in bars.values():
                bar.close()
        print(f"{path.name} ({kind}): {rows[-1]['frames']} frames, {time.perf_counter() - t0:.1f} s", file=sys.stderr)

    print(f"\nflow at {args.resize[0]}x{args.resize[1]}, undistort={not args.no_undistort}, "
          f"{'all' if args.frames == 0 else f'first {args.frames}'} frames; {time.perf_counter() - t_all:.1f} s in all\n")  # fmt: skip
    print(format_markdown(rows))
    if args.json:
        write_json_atomic(args.json, json_safe(rows))
        print(f"\nwrote {args.json}")
    if args.sheet:
        from dgslam.utils.image_io import write_image_atomic

        sheet = np.concatenate([realism.sheet_row(p, kind, args.frames) for p, kind in folders], 0)
        write_image_atomic(args.sheet, sheet)
        print(f"wrote {args.sheet}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
