#!/usr/bin/env python
"""Score the motion masks (semantic-only, depth-warp-only, fused) against ground-truth dynamic masks.

Per synthetic preset (generated into the cache on first use) and per pose source, over every
--kf-stride-th frame as a keyframe (keyframe k warped into the previous masks.window keyframes;
keyframe 0, with no window, is not scored), pooled IoU / precision / recall over the pixels with
valid depth, and `marked`, the fraction of valid pixels marked dynamic. See dgslam/masks/evaluate.py.

Poses: `gt` = ground truth; `frontend` = dgslam.frontend.Frontend run over every frame first
(without motion masks), its poses then used for the warps.

Examples:
  python scripts/eval_masks.py --presets balloon,moving_box,crowd,static --poses gt,frontend --json out/masks.json
  python scripts/eval_masks.py --presets crowd --grid out/masks_grid.png masks.residual=relative
  python scripts/eval_masks.py --presets walking_xyz --set seed=3 --frames 60 masks.semantic.provider=mediapipe
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import dgslam  # noqa: E402,F401  (first: it sets OMP_WAIT_POLICY before torch's OpenMP loads)
import torch  # noqa: E402

from dgslam.masks.evaluate import MASK_KINDS, MaskCounts, evaluate_sequence, mask_grid  # noqa: E402
from dgslam.masks.semantic import make_semantic_provider, read_mask_file  # noqa: E402
from dgslam.slam.config import load_slam_config  # noqa: E402
from dgslam.utils.cli import resolve_device  # noqa: E402
from dgslam.utils.image_io import write_image_atomic  # noqa: E402
from dgslam.utils.io import write_json_atomic  # noqa: E402


def frontend_poses(seq, cfg, device, cache_dir: Path | None = None) -> tuple[np.ndarray, float]:
    """Camera-to-world poses ``[N, 4, 4]`` of every frame from the front end (no masks), and its seconds.

    With ``cache_dir``, the poses are kept in ``<cache_dir>/<sequence>_<frames>_<hash of cfg.frontend>.npy``
    and read back on the next call with the same sequence, frame count and front-end config (the masks
    config does not enter: the front end runs without masks here); the seconds are then 0.
    """
    import dataclasses
    import hashlib
    import json

    from dgslam.frontend.frontend import Frontend

    cache = None
    if cache_dir is not None:
        key = hashlib.sha1(json.dumps(dataclasses.asdict(cfg.frontend), sort_keys=True, default=str).encode()).hexdigest()[:12]
        cache = Path(cache_dir).expanduser() / f"{Path(seq.path).name}_{len(seq)}_{key}.npy"
        if cache.is_file():
            poses = np.load(cache)
            if poses.shape == (len(seq), 4, 4):
                return poses, 0.0

    fe = Frontend(cfg.frontend, seq.intrinsics, device)
    t0 = time.perf_counter()
    from tqdm import tqdm

    for frame in tqdm(seq, desc=f"frontend {Path(seq.path).name}", total=len(seq)):
        if fe.track(frame).needs_mask:
            fe.complete_keyframe(frame.index, None)
    poses = fe.finish(None, None, 1)[0].numpy()
    if poses.shape[0] != len(seq):
        raise RuntimeError(f"frontend returned {poses.shape[0]} poses for {len(seq)} frames")
    sec = time.perf_counter() - t0
    if cache is not None:
        cache.parent.mkdir(parents=True, exist_ok=True)
        tmp = cache.with_name(cache.name + ".tmp.npy")
        np.save(tmp, poses)
        tmp.replace(cache)
    return poses, sec


def _fmt(x: float) -> str:
    return "  n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:5.3f}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--presets", default="balloon,moving_box,crowd,static", help="comma-separated synthetic presets")
    ap.add_argument("--poses", default="gt", help="comma-separated pose sources: gt, frontend")
    ap.add_argument("--json", type=Path, default=None, help="write rows {preset, poses, mask, iou, precision, recall, marked, frames}")
    ap.add_argument("--grid", type=Path, default=None, help="write a picture grid PNG (colour, depth, warp, semantic, fused, GT)")
    ap.add_argument("--grid-frames", type=int, default=2, help="grid rows per preset (evenly spread keyframes)")
    ap.add_argument("--set", action="append", default=[], metavar="key=value", help="generator override (repeatable), e.g. seed=3")
    ap.add_argument("--seed", type=int, default=0, help="generator seed")
    ap.add_argument("--frames", type=int, default=-1, help="frames the generator makes per preset; -1 = the preset's count")
    ap.add_argument("--max-frames", type=int, default=-1, help="score only the first N frames of each sequence (no regeneration); -1 = all")
    ap.add_argument("--kf-stride", type=int, default=5, help="frames between keyframes (30 Hz: 5 = 6 keyframes/s)")
    ap.add_argument("--cache-dir", default="~/.cache/dgslam", help="synthetic sequence cache")
    ap.add_argument("--seq", action="append", default=[], type=Path, help="also score this TUM-layout folder (needs dynamic_mask/)")
    ap.add_argument("--device", default="cpu", help="cpu | cuda | auto")
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads (1 is fastest on a busy 2-core machine)")
    ap.add_argument("--poses-cache", type=Path, default=None,
                    help="keep the front-end poses here and reuse them on the next run with the same front-end config "
                         "(e.g. ~/.cache/dgslam/frontend_poses); default: always recompute")
    ap.add_argument("--compare-prior", action="store_true",
                    help="also print IoU of the configured semantic provider against the generator's semantic_mask/ (people)")
    ap.add_argument("overrides", nargs="*", metavar="section.key=value", help="config overrides, e.g. masks.residual=relative")
    args = ap.parse_intermixed_args()

    torch.set_num_threads(args.threads)
    cfg = load_slam_config(None, args.overrides)
    if cfg.masks.semantic.provider == "none" and not any(o.startswith("masks.semantic.provider") for o in args.overrides):
        cfg.masks.semantic.provider = "synthetic"  # the generator's person prior, unless asked otherwise
    device = resolve_device(args.device)
    pose_kinds = [p.strip() for p in args.poses.split(",") if p.strip()]
    for p in pose_kinds:
        if p not in ("gt", "frontend"):
            ap.error(f"--poses: unknown pose source {p!r} (gt, frontend)")

    from dgslam.data.tum import TUMSequence

    sequences = []
    if args.presets:
        from dgslam.data.synthetic import ensure_sequence

        for name in [p.strip() for p in args.presets.split(",") if p.strip()]:
            folder = ensure_sequence(name, seed=args.seed, num_frames=args.frames, cache_dir=args.cache_dir, overrides=args.set)
            sequences.append((name, folder))
    sequences += [(p.name, p) for p in args.seq]

    rows, samples, titles, prior_rows, failed = [], [], [], [], []
    for name, folder in sequences:
        seq = TUMSequence(folder, end=args.max_frames if args.max_frames > 0 else -1, undistort=True)  # fr1/fr2 only
        if seq.ground_truth is None:
            raise SystemExit(f"{folder}: no groundtruth.txt")
        provider = make_semantic_provider(cfg.masks.semantic, folder)
        n_kf = len(range(0, len(seq), args.kf_stride))
        grid_at = set()
        if args.grid and n_kf > 1:
            picks = np.linspace(1, n_kf - 1, args.grid_frames + 2)[1:-1] if args.grid_frames > 0 else []
            grid_at = {int(round(p)) * args.kf_stride for p in picks}
        for kind in pose_kinds:
            extra_sec = ""
            if kind == "gt":
                poses = seq.ground_truth.poses
            else:
                try:
                    poses, sec = frontend_poses(seq, cfg, device, args.poses_cache)
                except Exception as e:  # noqa: BLE001 - report and go on with the other sequences
                    print(f"{name} [frontend]: the front end failed ({type(e).__name__}: {str(e)[:200]}); no rows", flush=True)
                    failed.append((name, kind))
                    continue
                extra_sec = f" (front end {sec:.0f} s)"
            prior = MaskCounts()

            def compare(k, sem, frame, prior=prior, folder=folder):
                p = Path(folder) / "semantic_mask" / f"{frame.name}.png"
                if args.compare_prior and p.is_file():
                    prior.add(sem, read_mask_file(p, "binary"), np.ones(sem.shape, bool))

            t0 = time.perf_counter()
            score = evaluate_sequence(seq, poses, cfg.masks, provider, args.kf_stride, device,
                                      grid_frames=grid_at if kind == pose_kinds[0] else (), extra=compare)
            dt = time.perf_counter() - t0
            for mk in MASK_KINDS:
                m = score.counts[mk].metrics()
                rows.append({"preset": name, "poses": kind, "mask": mk, **m})
            print(f"{name} [{kind}]: {score.counts['fused'].frames} keyframes scored in {dt:.1f} s{extra_sec}", flush=True)
            if args.compare_prior and prior.frames:
                prior_rows.append((name, kind, prior.metrics()))
            for s in score.samples:
                samples.append(s)
                titles.append(f"{name} {s.name}")

    # side-by-side table: one line per (preset, mask), pose sources as column groups
    print()
    head = f"{'preset':<12} {'mask':<9}" + "".join(f" | {k:^29}" for k in pose_kinds)
    sub = " " * 22 + "".join(" |  IoU  prec   rec  marked" for _ in pose_kinds)
    print(head)
    print(sub)
    for name, _ in sequences:
        for mk in MASK_KINDS:
            line = f"{name:<12} {mk:<9}"
            for kind in pose_kinds:
                r = next((r for r in rows if r["preset"] == name and r["poses"] == kind and r["mask"] == mk), None)
                if r is None:
                    line += f" | {'(failed)':^29}"
                    continue
                line += f" | {_fmt(r['iou'])} {_fmt(r['precision'])} {_fmt(r['recall'])} {_fmt(r['marked'])}"
            print(line)
    if "gt" in pose_kinds and "frontend" in pose_kinds:
        print("\nfused IoU, frontend / gt:")
        for name, _ in sequences:
            a = next(r for r in rows if r["preset"] == name and r["poses"] == "gt" and r["mask"] == "fused")
            b = next((r for r in rows if r["preset"] == name and r["poses"] == "frontend" and r["mask"] == "fused"), None)
            if b is None:
                continue
            ratio = b["iou"] / a["iou"] if a["iou"] and not math.isnan(a["iou"]) and not math.isnan(b["iou"]) else math.nan
            print(f"  {name:<12} {_fmt(ratio)}")
    for name, kind, m in prior_rows:
        print(f"prior {cfg.masks.semantic.provider} vs generator semantic_mask, {name}: IoU {_fmt(m['iou'])} "
              f"precision {_fmt(m['precision'])} recall {_fmt(m['recall'])} over {m['frames']} frames (all pixels)")
    if args.json:
        clean = [{k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()} for r in rows]
        write_json_atomic(args.json, clean)
        print(f"wrote {args.json}")
    if args.grid and samples:
        write_image_atomic(args.grid, mask_grid(samples, titles=titles))
        print(f"wrote {args.grid}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
