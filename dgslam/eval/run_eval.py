"""The scores of a finished run folder: ATE and drift against the ground truth, reconstruction against the synthetic
scene's static points, rendering metrics of the keyframes (written into its ``metrics.json``).

Only the written files and the sequence's ground truth are read: the pipeline itself never sees the ground truth.
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import trimesh

from dgslam.eval.ate import ate
from dgslam.eval.recon import first_pose_alignment, observed_points, recon_metrics
from dgslam.eval.render_metrics import render_metrics
from dgslam.eval.rpe import consecutive_rpe_medians, rpe
from dgslam.eval.trajectory import Trajectory, read_trajectory, write_trajectory
from dgslam.utils.io import atomic_path

log = logging.getLogger("dgslam.slam")

RECON_GT_NAME = "static_points.ply"  # the synthetic generator's static point cloud, beside the sequence
RECON_CULL_STRIDE = 5  # every 5th frame's GT pose and depth decide which GT points count as observed


def recon_against_observed(out: Path, seq, gt_geom: Path, align, stride: int = RECON_CULL_STRIDE) -> dict:
    """Recon metrics of ``out/mesh.ply`` (placed by ``align``) against the GT points the run's frames observed.

    The culled ground truth is written to ``out/gt_observed_points.ply`` so ``eval.py recon`` can reproduce it.
    """
    pts = np.asarray(trimesh.load(str(gt_geom), process=False).vertices, np.float64)
    valid = seq.ground_truth_valid()
    idx = [i for i in range(0, len(seq), stride) if valid[i]]
    seen = observed_points(pts, (seq[i].depth for i in idx), (seq.ground_truth.poses[i] for i in idx), seq.intrinsics)
    if not seen.any():
        raise ValueError(f"no ground-truth point of {gt_geom} is observed by the frames")
    gt_obs = out / "gt_observed_points.ply"
    with atomic_path(gt_obs) as tmp:
        trimesh.PointCloud(pts[seen]).export(str(tmp), file_type="ply")
    res = recon_metrics(out / "mesh.ply", gt_obs, transform=align).to_json()
    res.update(gt_points_observed=int(seen.sum()), gt_points_total=len(pts), gt_cull_stride=stride)
    return res


def drift_metrics(gt, est, max_dt: float) -> dict:
    """TUM's drift figures (its evaluate_rpe.py with ``--fixed_delta --delta 1 --delta_unit s``): the RMSE of the
    translational (m/s) and rotational (deg/s) relative pose error over every pair of poses 1 s apart; ``rpe_error``
    when the run is shorter than that."""
    try:
        r = rpe(gt, est, delta=1.0, delta_unit="seconds", all_pairs=True, align="none", max_dt=max_dt)
    except ValueError as e:
        return {"rpe_error": str(e)}
    return {"rpe_trans_m_per_s": r.trans_stats["rmse"], "rpe_rot_deg_per_s": r.rot_stats["rmse"],
            "rpe_pairs": int(len(r.trans_errors))}


def frame_drift_metrics(gt, est, max_dt: float) -> dict:
    """Per-frame drift: ``rpe_rot_deg_median`` (deg) and ``rpe_trans_m_median`` (m), the median RPE over consecutive
    frame pairs; None without ground truth (``gt`` None) or with fewer than two matched poses."""
    if gt is None:
        return {"rpe_rot_deg_median": None, "rpe_trans_m_median": None}
    try:
        return consecutive_rpe_medians(gt, est, max_dt)
    except ValueError:
        return {"rpe_rot_deg_median": None, "rpe_trans_m_median": None}


def evaluate_run(writer, seq) -> None:
    """ATE (ground truth), reconstruction (``static_points.ply``) and render metrics of a finished run folder
    (``writer``: its :class:`dgslam.slam.outputs.RunWriter`)."""
    out = writer.dir
    cfg = writer.cfg
    align = None
    frame_drift = frame_drift_metrics(None, None, cfg.eval.max_dt)
    if seq.ground_truth is None and getattr(seq, "ground_truth_error", None):
        log.warning("ATE not computed: %s", seq.ground_truth_error)
        writer.write_metrics(ate_error=seq.ground_truth_error)
    if seq.ground_truth is not None:
        gt = Trajectory.from_ground_truth(seq.ground_truth)
        if len(gt):
            write_trajectory(out / "traj_gt.txt", gt)  # for the report and the viewer (scoring only)
            est = read_trajectory(out / "traj_est.txt")
            try:
                r = ate(gt, est, align=cfg.eval.align, max_dt=cfg.eval.max_dt)
                writer.write_metrics(ate=r.to_json(), ate_rmse_m=r.stats["rmse"])
                align = first_pose_alignment(gt, est, cfg.eval.max_dt)
                # the field mixes alignments (DG-SLAM's code and WildGS-SLAM align with scale): both, labelled
                r3 = ate(gt, est, align="sim3", max_dt=cfg.eval.max_dt)
                writer.write_metrics(ate_sim3_rmse_m=r3.stats["rmse"], ate_sim3_scale=r3.scale)
            except ValueError as e:  # too few matched poses (a very short run): the run stands, unscored
                log.warning("ATE not computed: %s", e)
                writer.write_metrics(ate_error=str(e))
            writer.write_metrics(**drift_metrics(gt, est, cfg.eval.max_dt))
            frame_drift = frame_drift_metrics(gt, est, cfg.eval.max_dt)
    writer.write_metrics(**frame_drift)
    gt_geom = Path(seq.path) / RECON_GT_NAME
    if (out / "mesh.ply").is_file() and gt_geom.is_file() and align is not None:
        try:
            writer.write_metrics(recon=recon_against_observed(out, seq, gt_geom, align))
        except ValueError as e:
            log.warning("reconstruction metrics not computed: %s", e)
    if (out / "keyframes").is_dir():
        try:
            rm = render_metrics(out)
            writer.write_metrics(psnr=rm.psnr, ssim=rm.ssim)
        except ValueError as e:
            log.warning("render metrics not computed: %s", e)
