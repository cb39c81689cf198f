"""Coarse-tracking benchmark: this front end vs Open3D's frame-to-frame RGB-D odometry and its dense SLAM.

Used by ``scripts/bench_tracking.py``. Every method sees the same frames (loaded once, at the
working resolution ``resize``); ATE is SE(3)-aligned RMSE from :func:`dgslam.eval.ate.ate`, per-frame
drift the median RPE over consecutive frames (:func:`dgslam.eval.rpe.consecutive_rpe_medians`);
frames per second count tracking only (not loading).

Open3D: ``compute_rgbd_odometry`` between consecutive frames (source = frame k, target = frame
k-1, initialised with the previous relative motion), chained: ``T_wc[k] = T_wc[k-1] @ T_{k-1<-k}``;
a failed registration repeats the previous relative motion.

Open3D dense (``open3d_dense``): frame-to-model ICP against a raycast TSDF, :mod:`dgslam.eval.open3d_dense`.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import cv2
import numpy as np
import torch
from tqdm import tqdm

from dgslam.data.cameras import TUM_CAMERAS, camera_from_name, parse_camera_arg
from dgslam.data.frame import Frame
from dgslam.data.tum import TUMSequence
from dgslam.eval.ate import ate
from dgslam.eval.open3d_dense import Open3DDenseConfig, track_dense
from dgslam.eval.rpe import consecutive_rpe_medians
from dgslam.eval.trajectory import Trajectory
from dgslam.frontend.config import FrontendConfig
from dgslam.frontend.frontend import Frontend


@dataclass
class LoadedSequence:
    name: str
    frames: list[Frame]
    gt: Trajectory
    dynamic: Optional[list[np.ndarray]]  # [H, W] bool per frame (True = moving), synthetic only


@dataclass
class Row:
    method: str
    sequence: str
    masks: str
    ate_rmse_m: float
    fps: float
    frames: int
    ms_flow: float = float("nan")
    ms_ba: float = float("nan")
    ms_other: float = float("nan")
    keyframes: int = 0
    rpe_rot_deg_median: float = float("nan")  # degrees, median RPE rotation over consecutive frames
    rpe_trans_m_median: float = float("nan")  # metres, median RPE translation over consecutive frames

    def json(self) -> dict:
        return dict(method=self.method, sequence=self.sequence, masks=self.masks, ate_rmse_m=self.ate_rmse_m,
                    fps=self.fps, frames=self.frames, rpe_rot_deg_median=self.rpe_rot_deg_median,
                    rpe_trans_m_median=self.rpe_trans_m_median)


def _read_masks(folder: Path, frames: list[Frame]) -> list[np.ndarray]:
    out = []
    H, W = frames[0].depth.shape
    for f in frames:
        p = folder / "dynamic_mask" / f"{f.name}.png"
        m = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if m is None:
            raise FileNotFoundError(f"ground-truth dynamic mask missing or unreadable: {p}")
        if m.ndim == 3:
            m = m[..., 0]
        m = cv2.resize(m, (W, H), interpolation=cv2.INTER_NEAREST)
        out.append(m > 127)
    return out


def load(path: Path, name: str, camera, resize: tuple[int, int], undistort: bool, max_frames: int,
         with_masks: bool) -> LoadedSequence:
    """Frames of a TUM-layout folder at ``resize`` (width, height), its ground truth and (optionally) GT masks."""
    seq = TUMSequence(path, intrinsics=camera, resize=list(resize), undistort=undistort,
                      end=max_frames if max_frames > 0 else -1)
    frames = list(seq)
    if seq.ground_truth is None:
        raise FileNotFoundError(f"{path}: no groundtruth.txt; the benchmark needs ground truth")
    gt = Trajectory.from_ground_truth(seq.ground_truth)
    dyn = _read_masks(path, frames) if with_masks else None
    return LoadedSequence(name, frames, gt, dyn)


def tum_camera(path: Path, camera_arg: Optional[str]):
    """The camera of a ``--tum`` folder: ``--camera`` if given, else a freiburg name in the path, else an error."""
    if camera_arg:
        key = camera_arg.strip().lower()
        return TUM_CAMERAS[key] if key in TUM_CAMERAS else parse_camera_arg(camera_arg)
    name = camera_from_name(path)
    if name is None:
        raise ValueError(f"--tum {path}: no camera given (--camera fr1|fr2|fr3|FX,FY,CX,CY) and none named in the path")
    return TUM_CAMERAS[name]


def _ate(seq: LoadedSequence, poses: np.ndarray) -> float:
    est = Trajectory(np.array([f.timestamp for f in seq.frames]), poses)
    return float(ate(seq.gt, est, align="se3").stats["rmse"])


def _row(method: str, seq: LoadedSequence, masks: str, poses: np.ndarray, seconds: float, **extra) -> Row:
    """A row scored against ``seq``'s ground truth: camera-to-world ``poses [N, 4, 4]`` tracked in ``seconds``."""
    est = Trajectory(np.array([f.timestamp for f in seq.frames]), poses)
    n = len(seq.frames)
    return Row(method, seq.name, masks, _ate(seq, poses), n / seconds, n, **extra, **consecutive_rpe_medians(seq.gt, est))


def track_sequence(seq: LoadedSequence, cfg: FrontendConfig, device: torch.device, use_masks: bool,
                   progress: bool = True) -> tuple[Frontend, np.ndarray, float]:
    """Run the front end over every frame (with the GT static masks when ``use_masks``) and finalize.

    Returns (the front end, camera-to-world poses ``[N, 4, 4]`` of every frame, seconds spent).
    """
    fe = Frontend(cfg, seq.frames[0].intrinsics, device)
    t0 = time.perf_counter()
    it = tqdm(seq.frames, desc=f"frontend {seq.name} masks={'gt' if use_masks else 'none'}", disable=not progress,
              leave=False)
    for k, f in enumerate(it):
        static = None
        if use_masks and seq.dynamic is not None:
            static = torch.from_numpy(~seq.dynamic[k])
        if fe.track(f, static).needs_mask:  # the keyframe keeps the frame's mask for its other rounds
            fe.complete_keyframe(f.index, None)
    poses = fe.finish(None, None, 1)[0].numpy()
    return fe, poses, time.perf_counter() - t0


def run_frontend(seq: LoadedSequence, cfg: FrontendConfig, device: torch.device, use_masks: bool,
                 progress: bool = True) -> Row:
    fe, poses, dt = track_sequence(seq, cfg, device, use_masks, progress)
    n = len(seq.frames)
    tm = fe.timings
    fin = dt - (tm["flow"] + tm["ba"] + tm["other"])  # finalize (global BA, filler)
    return _row("frontend", seq, "gt" if use_masks else "none", poses, dt, ms_flow=1000 * tm["flow"] / n,
                ms_ba=1000 * tm["ba"] / n, ms_other=1000 * (tm["other"] + fin) / n, keyframes=len(fe.all_keyframe_ids()))


def run_open3d(seq: LoadedSequence, term: str, depth_max: float = 4.0, max_depth_diff: float = 0.07) -> Row:
    """Chained frame-to-frame Open3D RGB-D odometry with the ``color`` or ``hybrid`` Jacobian."""
    import open3d as o3d

    intr = seq.frames[0].intrinsics
    H, W = seq.frames[0].depth.shape
    pinhole = o3d.camera.PinholeCameraIntrinsic(W, H, intr.fx, intr.fy, intr.cx, intr.cy)
    jac = (o3d.pipelines.odometry.RGBDOdometryJacobianFromColorTerm() if term == "color"
           else o3d.pipelines.odometry.RGBDOdometryJacobianFromHybridTerm())
    option = o3d.pipelines.odometry.OdometryOption(depth_diff_max=max_depth_diff, depth_min=0.0, depth_max=depth_max)

    def rgbd(f: Frame):
        color = o3d.geometry.Image(np.ascontiguousarray((f.rgb * 255).clip(0, 255).astype(np.uint8)))
        depth = o3d.geometry.Image(np.ascontiguousarray(f.depth.astype(np.float32)))
        return o3d.geometry.RGBDImage.create_from_color_and_depth(color, depth, depth_scale=1.0, depth_trunc=depth_max,
                                                                  convert_rgb_to_intensity=True)

    t0 = time.perf_counter()
    poses = [np.eye(4)]
    prev = rgbd(seq.frames[0])
    rel = np.eye(4)
    for f in seq.frames[1:]:
        cur = rgbd(f)
        ok, T, _ = o3d.pipelines.odometry.compute_rgbd_odometry(cur, prev, pinhole, rel, jac, option)
        if ok:
            rel = np.asarray(T)
        poses.append(poses[-1] @ rel)
        prev = cur
    return _row(f"open3d_{term}", seq, "none", np.stack(poses), time.perf_counter() - t0)


def run_open3d_dense(seq: LoadedSequence, cfg: Open3DDenseConfig, traj_path: Optional[Path] = None) -> Row:
    """Open3D's dense RGB-D SLAM (frame-to-model ICP on a raycast TSDF); ``traj_path``: write its TUM trajectory."""
    res = track_dense(seq.frames, cfg, traj_path)
    if res.failed:
        print(f"[open3d_dense] {seq.name}: ICP failed on {len(res.failed)} frames (previous motion repeated): "
              f"{res.failed[:10]}", flush=True)
    return _row("open3d_dense", seq, "none", res.poses, res.seconds)


def format_rows(rows: list[Row]) -> str:
    """Side-by-side table; ``vs o3d`` = ATE / the better Open3D odometry ATE (colour or hybrid, not the dense SLAM)
    on the same sequence; ``RPE deg`` / ``RPE mm``: median RPE over consecutive frames."""
    best = {}
    for r in rows:
        if r.method in ("open3d_color", "open3d_hybrid"):
            best[r.sequence] = min(best.get(r.sequence, float("inf")), r.ate_rmse_m)
    none_fe = {r.sequence: r.ate_rmse_m for r in rows if r.method == "frontend" and r.masks == "none"}
    head = (f"{'sequence':<24} {'method':<14} {'masks':<5} {'ATE cm':>8} {'vs o3d':>7} {'none/gt':>8} {'fps':>6} "
            f"{'ms flow':>8} {'ms BA':>7} {'ms other':>8} {'KFs':>4} {'frames':>6} {'RPE deg':>8} {'RPE mm':>7}")
    lines = [head, "-" * len(head)]
    for r in rows:
        ratio = r.ate_rmse_m / best[r.sequence] if r.sequence in best and best[r.sequence] > 0 else float("nan")
        gain = (none_fe[r.sequence] / r.ate_rmse_m
                if (r.method == "frontend" and r.masks == "gt" and r.sequence in none_fe and r.ate_rmse_m > 0)
                else float("nan"))
        lines.append(
            f"{r.sequence:<24} {r.method:<14} {r.masks:<5} {100 * r.ate_rmse_m:8.2f} {ratio:7.2f} "
            + (f"{gain:8.2f}" if gain == gain else f"{'':>8}")
            + f" {r.fps:6.2f} "
            + (f"{r.ms_flow:8.0f} {r.ms_ba:7.0f} {r.ms_other:8.0f} {r.keyframes:4d}" if r.method == "frontend"
               else f"{'':>8} {'':>7} {'':>8} {'':>4}")
            + f" {r.frames:6d} {r.rpe_rot_deg_median:8.3f} {1000 * r.rpe_trans_m_median:7.2f}"
        )
    return "\n".join(lines)
