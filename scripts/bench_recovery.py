#!/usr/bin/env python
"""Tracking loss and recovery: each scenario's sequence clean, with its fault and recovery on, with its fault and
recovery off (``recovery.enabled=false``); ATE (SE(3)), rendering PSNR, frames lost and relocalisations.

The ATE of a run with lost frames is over the frames it gave a pose; "clean, same frames" is the clean run's ATE over
exactly those frames (its trajectory filtered to their time stamps), so the two compare like for like.

Two rendering scores: ``psnr``, each run's own keyframes (what ``metrics.json`` says; runs whose keyframe sets differ
are scored on different views), and ``view_psnr``, every run of a scenario on the same views
(:func:`dgslam.eval.map_views.map_view_scores`): every ``--view-stride``-th frame of the sequence outside the fault's
frames that the clean run and the recovery run both gave a pose, the run's final map rendered from its own pose of
the frame at the mapping resolution, its brightness matched to the frame by a least-squares gain and offset, scored
over the ground truth's static pixels (all pixels on fr1/rpy, a static scene).

Scenarios (``--scenarios``, comma-separated):

* ``tum_gap``: fr1/rpy head100 (real Kinect) with 28 frames dropped (50-77): the camera swings away and back during
  the gap and comes back over mapped space;
* ``tum_gap_away``: the same with frames 30-57 dropped: after the gap the camera looks at space the map has not seen
  (about 75 deg away), so no relocalisation is possible until it turns back;
* ``blackout``: synthetic walking_xyz, 150 frames, 2 s (60 frames, 60-119) of empty colour and depth;
* ``cover``: synthetic walking_xyz, 150 frames, a hand over the lens for 1 s (frames 60-89).

Usage:
  python scripts/bench_recovery.py --json output/bench_recovery.json
  python scripts/bench_recovery.py --scenarios blackout,cover
  python scripts/bench_recovery.py --reuse      # score the finished run folders under --out again, run the rest
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dgslam.sweep.jobs import ROOT, TUM_OVERRIDES, fmt, run_one  # noqa: E402
from dgslam.utils.io import write_json_atomic  # noqa: E402

SHARED = ROOT.parent / "shared" / "data"
SYNTH = ROOT / "configs" / "synthetic_slam" / "walking_xyz.yaml"
BASE = ROOT / "configs" / "base.yaml"


def scenarios() -> dict[str, tuple[Path, list[str], list[str]]]:
    """name -> (config, overrides of the sequence, the fault's overrides)."""
    head = SHARED / "tum_fr1_rpy_head100"
    tum = TUM_OVERRIDES + [f"data.sequence={head}", "data.camera='fr1'", "masks.semantic.provider=none"]
    syn = ["data.synthetic_frames=150"]
    return {
        "tum_gap": (BASE, tum, ["data.faults=[drop:50-77]"]),
        "tum_gap_away": (BASE, tum, ["data.faults=[drop:30-57]"]),
        "blackout": (SYNTH, syn, ["data.faults=[blackout:60-119]"]),
        "cover": (SYNTH, syn, ["data.faults=[cover:60-89]"]),
    }


def ate_on_frames(clean_dir: Path, fault_dir: Path, cfg_path: Path, overrides: list[str]):
    """The clean run's ATE RMSE (m) over the time stamps the fault run has poses for."""
    from dgslam.data import load_sequence
    from dgslam.eval import ate, read_trajectory
    from dgslam.eval.trajectory import Trajectory
    from dgslam.slam.run import load_run_config

    cfg = load_run_config(cfg_path, overrides)
    seq = load_sequence(cfg.data)
    gt = Trajectory.from_ground_truth(seq.ground_truth)
    clean = read_trajectory(clean_dir / "traj_est.txt")
    keep = set(read_trajectory(fault_dir / "traj_est.txt").timestamps.round(6).tolist())
    sel = [i for i, t in enumerate(clean.timestamps.round(6).tolist()) if t in keep]
    sub = Trajectory(clean.timestamps[sel], clean.poses[sel])
    return ate(gt, sub, align=cfg.eval.align, max_dt=cfg.eval.max_dt).stats["rmse"]


def fault_frames(fault: str, n: int) -> set[int]:
    """``data.faults=[kind:a-b, ...]`` -> the sequence indices ``< n`` the faults touch (dgslam.data.faults)."""
    import yaml

    from dgslam.data.faults import parse_fault

    faults = [parse_fault(f) for f in yaml.safe_load(fault.split("=", 1)[1])]
    return {i for i in range(n) if any(f.covers(i) for f in faults)}


def view_scores(rows: list[dict], cfg_path: Path, overrides: list[str], fault: str, stride: int) -> None:
    """Add ``view_psnr`` / ``view_ssim`` / ``views`` to a scenario's rows: every run on the same views (module doc)."""
    from dgslam.data import load_sequence
    from dgslam.eval import read_trajectory
    from dgslam.eval.map_views import map_view_scores
    from dgslam.slam.run import load_run_config

    cfg = load_run_config(cfg_path, overrides)
    seq = load_sequence(cfg.data)
    skip = fault_frames(fault, len(seq))
    outs = {rows[0]["clean_out"], *(r["out"] for r in rows)}
    trajs = {o: read_trajectory(Path(o) / "traj_est.txt", nonfinite="drop") for o in outs
             if (Path(o) / "traj_est.txt").is_file()}
    need = [rows[0]["clean_out"]] + [r["out"] for r in rows if r["variant"] == "recovery"]
    have = [set(np.round(trajs[o].timestamps, 6).tolist()) if o in trajs else set() for o in need]
    views = [i for i in range(0, len(seq), stride)
             if i not in skip and all(round(float(seq.timestamps[i]), 6) in h for h in have)]
    for r in [{"out": rows[0]["clean_out"], "_clean": True}, *rows]:
        if r["out"] not in trajs or not (Path(r["out"]) / "map.ply").is_file() or not views:
            continue
        m = map_view_scores(Path(r["out"]) / "map.ply", trajs[r["out"]], seq, views, cfg.render, cfg.eval.max_dt,
                            cfg.mapping.downscale)
        if r.get("_clean"):
            for row in rows:
                row.update(clean_view_psnr=m.psnr, clean_view_ssim=m.ssim)
        else:
            r.update(view_psnr=m.psnr, view_ssim=m.ssim, views=views, views_missing=m.missing)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenarios", default="tum_gap,tum_gap_away,blackout,cover")
    ap.add_argument("--out", type=Path, default=ROOT / "output" / "bench_recovery")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--timeout", type=float, default=3600)
    ap.add_argument("--view-stride", type=int, default=10, help="frames between the common views scored (default 10)")
    ap.add_argument("--reuse", action="store_true", help="take the finished run folders of the same tasks under --out "
                    "as they are (their scores are recomputed), run only the others")
    args = ap.parse_args(argv)
    table = scenarios()
    rows = []
    clean_done: dict[str, dict] = {}
    for name in [s for s in args.scenarios.split(",") if s]:
        if name not in table:
            ap.error(f"unknown scenario {name!r} (known: {', '.join(table)})")
        cfg, seq_ov, fault = table[name]
        key = f"{cfg}|{seq_ov}"
        if key not in clean_done:
            print(f"[bench_recovery] clean run for {name} ...", flush=True)
            clean_done[key] = run_one("full", f"clean_{name}", cfg, seq_ov, args.out, args.timeout, reuse=args.reuse)
        clean = clean_done[key]
        if f"{key}|off" not in clean_done:  # the clean sequence without the checks: what recovery costs when nothing fails
            off = run_one("full", f"clean_{name}_no_recovery", cfg, seq_ov + ["recovery.enabled=false"], args.out,
                          args.timeout, reuse=args.reuse)
            clean_done[f"{key}|off"] = off
            rows.append({"scenario": name, "variant": "clean, no recovery", "fault": "-",
                         "ate_rmse_m": off.get("ate_rmse_m"), "clean_ate_rmse_m": clean.get("ate_rmse_m"),
                         "clean_same_frames_ate_rmse_m": clean.get("ate_rmse_m"), "psnr": off.get("psnr"),
                         "clean_psnr": clean.get("psnr"), "frames": off.get("frames"), "frames_lost": 0,
                         "relocalisations": 0, "losses": [], "status": off.get("status"), "out": off["out"],
                         "clean_out": clean["out"]})
        for label, extra in (("recovery", []), ("no recovery", ["recovery.enabled=false"])):
            print(f"[bench_recovery] {name}: fault, {label} ...", flush=True)
            r = run_one("full", f"{name}_{label.replace(' ', '_')}", cfg, seq_ov + fault + extra, args.out, args.timeout,
                        reuse=args.reuse)
            m = json.loads((Path(r["out"]) / "metrics.json").read_text()) if (Path(r["out"]) / "metrics.json").is_file() else {}
            same = None
            if r.get("ate_rmse_m") is not None and clean.get("ate_rmse_m") is not None:
                same = ate_on_frames(Path(clean["out"]), Path(r["out"]), cfg, seq_ov)
            rows.append({"scenario": name, "variant": label, "fault": fault[0].split("=", 1)[1],
                         "ate_rmse_m": r.get("ate_rmse_m"), "clean_ate_rmse_m": clean.get("ate_rmse_m"),
                         "clean_same_frames_ate_rmse_m": same, "psnr": r.get("psnr"), "clean_psnr": clean.get("psnr"),
                         "frames": r.get("frames"), "frames_lost": m.get("frames_lost"),
                         "relocalisations": m.get("relocalisations"), "losses": m.get("losses"),
                         "status": r.get("status"), "out": r["out"], "clean_out": clean["out"]})
        view_scores([r for r in rows if r["scenario"] == name], cfg, seq_ov, fault[0], args.view_stride)
        if args.json:
            write_json_atomic(args.json, rows)
    print(markdown(rows))
    return 0 if all(r["status"] == "done" for r in rows) else 1


def markdown(rows: list[dict]) -> str:
    lines = ["| scenario | fault | variant | frames with pose | lost | relocalised | ATE cm | clean ATE cm (all / same frames) "
             "| ATE / clean same | PSNR dB, own keyframes (clean) | PSNR dB, common views (clean) | views |",
             "|" + "---|" * 12]
    for r in rows:
        a, c, s = r["ate_rmse_m"], r["clean_ate_rmse_m"], r["clean_same_frames_ate_rmse_m"]
        ratio = a / s if (a is not None and s) else None
        lines.append(
            f"| {r['scenario']} | {r['fault']} | {r['variant']} | {fmt(r['frames'], 'd')} | {fmt(r['frames_lost'], 'd')} | "
            f"{fmt(r['relocalisations'], 'd')} | {fmt(None if a is None else a * 100, '.2f')} | "
            f"{fmt(None if c is None else c * 100, '.2f')} / {fmt(None if s is None else s * 100, '.2f')} | "
            f"{fmt(ratio, '.2f')} | {fmt(r['psnr'], '.2f')} ({fmt(r['clean_psnr'], '.2f')}) | "
            f"{fmt(r.get('view_psnr'), '.2f')} ({fmt(r.get('clean_view_psnr'), '.2f')}) | {len(r.get('views') or [])} |")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
