"""Evaluate SLAM output against ground truth.

Subcommands:
  ate GT.txt EST.txt   absolute trajectory error (TUM format files, camera-to-world)
  rpe GT.txt EST.txt   relative pose error over a frame or time delta
  recon MESH GT        reconstruction accuracy / completion (cm) / completion ratio (%), NICE-SLAM protocol
  render RUN_DIR       PSNR / SSIM of a run's rendered keyframes against the inputs, over static pixels

Examples:
  python scripts/eval.py ate groundtruth.txt est.txt --align se3 --json out/ate.json --plot out/
  python scripts/eval.py rpe groundtruth.txt est.txt --delta 30 --json out/rpe.json
  python scripts/eval.py rpe groundtruth.txt est.txt --delta-s 1.0
  python scripts/eval.py recon output/run/mesh.ply seq/static_points.ply --traj output/run/traj_est.txt --gt-traj seq/groundtruth.txt
  python scripts/eval.py render output/run

Non-finite rows (e.g. ScanNet's invalid poses) are skipped and counted in the table and JSON.
Defaults come from the eval section of configs/base.yaml (dgslam/eval/config.py).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from dgslam.data.errors import DatasetError
from dgslam.eval.ate import ate
from dgslam.eval.config import EvalConfig
from dgslam.eval.plots import plot_ate, plot_rpe
from dgslam.eval.recon import first_pose_alignment, recon_metrics
from dgslam.eval.render_metrics import render_metrics
from dgslam.eval.rpe import rpe
from dgslam.eval.trajectory import read_trajectory
from dgslam.utils.io import write_json_atomic


def _common(p: argparse.ArgumentParser, defaults: EvalConfig) -> None:
    p.add_argument("gt", type=Path, help="ground-truth trajectory, TUM format (timestamp tx ty tz qx qy qz qw)")
    p.add_argument("est", type=Path, help="estimated trajectory, TUM format")
    p.add_argument("--align", choices=["se3", "sim3", "none"], default=defaults.align,
                   help=f"alignment of the estimate to the ground truth (default {defaults.align})")
    p.add_argument("--max-dt", type=float, default=defaults.max_dt,
                   help=f"seconds; timestamp association tolerance (default {defaults.max_dt})")
    p.add_argument("--json", type=Path, default=None, help="write the metrics as JSON here")
    p.add_argument("--plot", type=Path, default=None, metavar="DIR", help="write PNG plots into DIR")


def _trajectories(args):
    return read_trajectory(args.gt, nonfinite="keep"), read_trajectory(args.est, nonfinite="keep")


def _report(r, args, plot, extra: dict | None = None, lines: tuple = ()) -> int:
    """Print ``r``'s table (and ``lines``), write its JSON (with the input paths and ``extra``) and its plots
    (``plot(r, dir)``) where asked."""
    print(r.table())
    for line in lines:
        print(line)
    out = r.to_json()
    out.update(gt=str(args.gt), est=str(args.est), **(extra or {}))
    if args.json:
        write_json_atomic(args.json, out)
    if args.plot:
        for p in plot(r, args.plot):
            print(f"wrote {p}")
    return 0


def cmd_ate(args) -> int:
    gt, est = _trajectories(args)
    r = ate(gt, est, align=args.align, max_dt=args.max_dt)
    if args.align == "sim3":
        return _report(r, args, plot_ate)
    # the field mixes alignments (monocular methods, and some RGB-D papers, align with scale): the other one, labelled
    r3 = ate(gt, est, align="sim3", max_dt=args.max_dt)
    line = (f"Sim(3)-aligned ATE (with scale, as monocular methods report it): rmse {r3.stats['rmse']:.6f} m, "
            f"scale {r3.scale:.6f}; the figure above ({args.align}) is the one to compare RGB-D methods by")
    return _report(r, args, plot_ate, extra={"sim3": {"rmse": r3.stats["rmse"], "scale": r3.scale}}, lines=(line,))


def cmd_rpe(args) -> int:
    gt, est = _trajectories(args)
    if args.delta_s is not None:
        delta, unit = args.delta_s, "seconds"
    else:
        delta, unit = args.delta, "frames"
    r = rpe(gt, est, delta=delta, delta_unit=unit, all_pairs=args.all_pairs, align=args.align, max_dt=args.max_dt)
    if unit != "seconds":
        return _report(r, args, plot_rpe)
    per_s = {"trans_m_per_s": r.trans_stats["rmse"] / delta, "rot_deg_per_s": r.rot_stats["rmse"] / delta}
    line = (f"drift (TUM evaluate_rpe, RMSE over pairs {delta:g} s apart, per second): {per_s['trans_m_per_s']:.6f} m/s, "
            f"{per_s['rot_deg_per_s']:.4f} deg/s")
    return _report(r, args, plot_rpe, extra=per_s, lines=(line,))


def cmd_recon(args) -> int:
    T = None
    if (args.traj is None) != (args.gt_traj is None):
        raise ValueError("--traj and --gt-traj go together (the first poses place the mesh in the GT frame)")
    if args.traj is not None:
        T = first_pose_alignment(read_trajectory(args.gt_traj, nonfinite="drop"), read_trajectory(args.traj, nonfinite="drop"),
                                 args.max_dt)
    res = recon_metrics(args.mesh, args.gt, n_points=args.points, ratio_threshold=args.threshold, seed=args.seed,
                        transform=T)
    print(res.table())
    out = res.to_json()
    out.update(mesh=str(args.mesh), gt=str(args.gt), aligned=T is not None)
    if args.json:
        write_json_atomic(args.json, out)
    return 0


def cmd_render(args) -> int:
    m = render_metrics(args.run_dir)
    print(m.table())
    if args.json:
        write_json_atomic(args.json, m.to_json())
    return 0


def _add_recon_render(sub, d: EvalConfig) -> None:
    p = sub.add_parser("recon", help="reconstruction accuracy / completion (cm), completion ratio (%%)",
                       description="NICE-SLAM reconstruction metrics: points sampled from the mesh and the ground "
                       "truth (mesh or point cloud); accuracy = mean distance mesh -> GT, completion = GT -> mesh (cm), "
                       "completion ratio = % of GT points within --threshold.")
    p.add_argument("mesh", type=Path, help="reconstructed mesh (PLY/OBJ)")
    p.add_argument("gt", type=Path, help="ground-truth mesh or point cloud (e.g. the synthetic static_points.ply)")
    p.add_argument("--points", type=int, default=200_000, help="points sampled from each side (default 200000)")
    p.add_argument("--threshold", type=float, default=0.05, help="metres; completion-ratio distance (default 0.05)")
    p.add_argument("--seed", type=int, default=0, help="sampling seed (default 0)")
    p.add_argument("--traj", type=Path, default=None, help="estimated trajectory of the run: the mesh is moved into the "
                   "GT frame by T_gt(first) T_est(first)^-1 (needs --gt-traj)")
    p.add_argument("--gt-traj", type=Path, default=None, help="ground-truth trajectory for --traj")
    p.add_argument("--max-dt", type=float, default=d.max_dt, help="seconds; association tolerance for --traj")
    p.add_argument("--json", type=Path, default=None, help="write the metrics as JSON here")
    p.set_defaults(func=cmd_recon)

    p = sub.add_parser("render", help="PSNR / SSIM of a run's rendered keyframes (static pixels)",
                       description="PSNR (dB) and SSIM of RUN_DIR/keyframes/*_render.png against *_input.png over "
                       "pixels that *_mask.png marks static.")
    p.add_argument("run_dir", type=Path, help="a run folder written by scripts/run_slam.py")
    p.add_argument("--json", type=Path, default=None, help="write the metrics as JSON here")
    p.set_defaults(func=cmd_render)


def build_parser() -> argparse.ArgumentParser:
    """The parser; other evaluations (recon, render) add their subcommands with ``sub.add_parser``."""
    d = EvalConfig()
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True, metavar="{ate,rpe,recon,render}")

    p = sub.add_parser("ate", help="absolute trajectory error (metres)", description="Absolute trajectory error: "
                       "associate by timestamp, align, report rmse/mean/median/std/min/max (m) and n.")
    _common(p, d)
    p.set_defaults(func=cmd_ate)

    p = sub.add_parser("rpe", help="relative pose error (metres, degrees)", description="Relative pose error over "
                       "a frame delta (--delta) or a time delta (--delta-s): translation (m) and rotation (deg).")
    _common(p, d)
    p.set_defaults(align="none")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--delta", type=int, default=d.rpe_delta, help=f"frames between pair poses (default {d.rpe_delta})")
    g.add_argument("--delta-s", type=float, default=d.rpe_delta_s if d.rpe_delta_s > 0 else None,
                   help="seconds between pair poses (instead of --delta)")
    p.add_argument("--all-pairs", action=argparse.BooleanOptionalAction, default=d.rpe_all_pairs,
                   help="every pose with its partner (TUM evaluate_rpe); --no-all-pairs: consecutive pairs (evo default)")
    p.set_defaults(func=cmd_rpe)
    _add_recon_render(sub, d)
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (DatasetError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
