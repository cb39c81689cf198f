"""Run DG-SLAM on a sequence and write the run folder (trajectory, map, mesh, renders, metrics, log).

Examples:
  python scripts/run_slam.py configs/synthetic_slam/walking_xyz.yaml
  python scripts/run_slam.py configs/bonn/balloon.yaml data.root=/data --out output/balloon
  python scripts/run_slam.py configs/synthetic_slam/crowd.yaml --ablation configs/ablation/no_pruning.yaml
  dgslam run configs/synthetic_slam/walking_xyz.yaml --out output/w --viewer 8080   # watch it at 127.0.0.1:8080

The ATE (when the sequence has ground truth) is computed after the run from the written traj_est.txt with the
project's evaluator (dgslam.eval, which agrees with evo); see metrics.json in the output folder.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from dgslam.config import ConfigError
from dgslam.data.errors import DatasetError
from dgslam.slam.checkpoint import CheckpointError
from dgslam.slam.run import load_run_config, run_from_config
from dgslam.slam.runlock import RunFolderBusy
from dgslam.slam.worker import MappingWorkerError
from dgslam.frontend.network.checkpoint import CheckpointError as WeightsError
from dgslam.frontend.operators import WeightsNotFoundError
from dgslam.masks.semantic.files import MaskFileError
from dgslam.utils.cli import add_override_argument, debug_wanted, user_error
from dgslam.viz.live import RunViewer
from dgslam.viz.viewer import ViewerPortBusy, check_port


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="dgslam run", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("config", type=Path, help="SLAM config YAML (e.g. configs/synthetic_slam/walking_xyz.yaml)")
    add_override_argument(ap)
    ap.add_argument("--out", default=None, help="output folder (overrides output.dir)")
    ap.add_argument("--ablation", action="append", default=[], metavar="FILE",
                    help="an override file applied on top of the config (configs/ablation/*.yaml); repeatable")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    ap.add_argument("--viewer", nargs="?", type=int, const=8080, default=None, metavar="PORT",
                    help="serve the live map in the browser at http://127.0.0.1:PORT (default 8080; 0 = a free port)")
    ap.add_argument("--viewer-wait", type=float, default=0.0, metavar="S",
                    help="with --viewer: keep the page up S seconds after the run (-1 = until Ctrl-C)")
    ap.add_argument("--resume", action="store_true",
                    help="continue the run in --out (or output.dir) from its last checkpoint, with the same config "
                         "(refused, with the keys that differ, otherwise); the result equals an uninterrupted run's")
    ap.add_argument("--debug", action="store_true",
                    help="show the traceback of an error caused by the input (also DGSLAM_DEBUG=1)")
    args = ap.parse_intermixed_args(argv)
    cfg = None
    try:
        if args.viewer is not None:  # before the run starts, so a taken port leaves no run folder behind
            check_port("127.0.0.1", args.viewer)
        cfg = load_run_config(args.config, args.overrides, args.ablation, args.out)
        viewer = None
        if args.viewer is not None:
            viewer = RunViewer(args.viewer, float("inf") if args.viewer_wait < 0 else args.viewer_wait,
                               on_url=lambda url: print(f"viewer: {url}", file=sys.stderr, flush=True))
        m = run_from_config(cfg, progress=not args.no_progress, resume=args.resume, viewer=viewer)
    except (ConfigError, DatasetError, CheckpointError, RunFolderBusy, MaskFileError, WeightsError,
            WeightsNotFoundError, ViewerPortBusy) as e:
        return user_error(e, args.debug)
    except (OSError, MappingWorkerError) as e:  # an output write failed (disk full, file too large, read-only)
        if debug_wanted(args.debug):
            raise
        cause = e.__cause__ if isinstance(e, MappingWorkerError) and e.__cause__ is not None else e
        if not isinstance(cause, OSError) or cfg is None:
            raise
        what = str(e) if cause is e or str(cause) in str(e) else f"{e}: {cause}"
        print(f"error: {what}\n(the run stopped; every file left in {cfg.output.dir} is complete, metrics.json "
              f"says status failed where it could be written, and the last checkpoint is resumable with --resume)",
              file=sys.stderr)
        return 1
    if m.get("status") == "interrupted":
        print(f"interrupted after {m.get('frames')} frames: the trajectory so far, the map, metrics.json (status "
              f"interrupted) and a checkpoint are in {cfg.output.dir}; continue with the same command and --resume",
              file=sys.stderr)
        return 130
    print(summary(m, cfg.output.dir))
    return 0


def summary(m: dict, out: str) -> str:
    lines = [f"DG-SLAM run written to {out}"]
    lines.append(f"  frames {m.get('frames')}  keyframes {m.get('keyframes')}  Gaussians {m.get('num_gaussians')}  "
                 f"{m.get('fps', 0):.2f} frames/s  peak memory {m.get('peak_mb', 0):.0f} MiB")
    setup = m.get("setup") or {}
    lines.append(f"  one-time costs (not in frames/s): {m.get('setup_s', 0):.1f} s (sequence {setup.get('sequence_s', 0):.1f} s, "
                 f"renderer {setup.get('kernel_s', 0):.1f} s: CPU kernel {setup.get('kernel', '-')})")
    tr = m.get("tracking", {})
    lines.append(f"  fine tracking: {tr.get('refined')} refined, {tr.get('kept_coarse')} kept coarse, "
                 f"{tr.get('failures')} failures")
    if m.get("ate_rmse_m") is not None:
        sim3 = (f"; Sim(3)-aligned {m['ate_sim3_rmse_m'] * 100:.2f} cm, scale {m['ate_sim3_scale']:.3f}"
                if m.get("ate_sim3_rmse_m") is not None else "")
        lines.append(f"  ATE RMSE {m['ate_rmse_m'] * 100:.2f} cm (align {m['ate']['align']}, {m['ate']['n']} poses{sim3})")
    if m.get("rpe_trans_m_per_s") is not None:
        lines.append(f"  drift (TUM RPE over 1 s): {m['rpe_trans_m_per_s']:.4f} m/s, {m['rpe_rot_deg_per_s']:.3f} deg/s")
    if m.get("recon"):
        r = m["recon"]
        lines.append(f"  reconstruction: accuracy {r['acc_cm']:.2f} cm, completion {r['comp_cm']:.2f} cm, "
                     f"completion ratio {r['comp_ratio']:.1f} %")
    if m.get("psnr") is not None:
        lines.append(f"  rendering (static pixels): PSNR {m['psnr']:.2f} dB, SSIM {m['ssim']:.3f}")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
