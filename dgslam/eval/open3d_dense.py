"""A dense RGB-D SLAM peer for ``scripts/bench_tracking.py``: Open3D's KinectFusion-style ``t.pipelines.slam``.

Frame-to-model tracking: the model is a TSDF on a hashed voxel-block grid (``slam.Model``); each frame k > 0 is
registered by point-to-plane ICP (a three-level pyramid) against the model raycast from frame k-1's pose, then
integrated at its new pose, and the model is raycast again from there for frame k+1. This is the loop of Open3D's
``examples/python/t_reconstruction_system/dense_slam.py``, run on the CPU on our frames (metric float depth, so
``depth_scale`` 1).

Poses: camera-to-world ``[4, 4]``, the world being frame 0's camera. A failed registration (Open3D raises, or the
transformation is not finite) repeats the previous relative motion and is counted.

With more than one OpenMP thread the poses vary from run to run in the last digits (Open3D's parallel reductions;
about 1 mm after ten frames of a synthetic room); with ``OMP_NUM_THREADS=1`` they repeat exactly.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from dgslam.data.frame import Frame
from dgslam.eval.trajectory import Trajectory, write_trajectory


@dataclass
class Open3DDenseConfig:
    """Parameters of the Open3D dense SLAM peer (defaults: Open3D's dense_slam example, except ``depth_max``)."""

    voxel_size: float = 3.0 / 512  # metres per TSDF voxel (5.86 mm, the example's 3 m / 512)
    block_resolution: int = 16  # voxels per side of a voxel block (16^3 voxels per block)
    block_count: int = 40000  # voxel blocks the hash map is sized for (it grows past this when needed)
    depth_min: float = 0.1  # metres, nearest depth the raycast keeps
    depth_max: Optional[float] = None  # metres, farthest depth tracked, fused and raycast; null = from the sequence
    depth_max_percentile: float = 99.0  # null depth_max: this percentile of the valid depth of the first frames...
    depth_max_frames: int = 10  # ... of this many first frames ...
    depth_max_margin: float = 1.2  # ... times this margin ...
    depth_max_cap: float = 4.0  # ... and at most this many metres (TUM's Kinect is noisy beyond ~4 m)
    trunc_voxel_multiplier: float = 8.0  # TSDF truncation distance in voxels (8 x 5.86 mm = 4.7 cm)
    odometry_distance_thr: float = 0.07  # metres, the largest point-to-plane correspondence distance in ICP
    icp_iterations: tuple[int, ...] = (6, 3, 1)  # ICP iterations per pyramid level, coarsest first
    depth_scale: float = 1.0  # raw depth units per metre (our frames hold metres)
    integrate_color: bool = True  # fuse colour into the model as the example does (tracking uses depth only)

    def __post_init__(self):
        if self.voxel_size <= 0 or self.block_resolution < 1 or self.block_count < 1:
            raise ValueError("voxel_size must be > 0 and block_resolution, block_count >= 1")
        if self.depth_max is not None and self.depth_max <= self.depth_min:
            raise ValueError(f"depth_max {self.depth_max} must exceed depth_min {self.depth_min}")
        if not self.icp_iterations or any(i < 1 for i in self.icp_iterations):
            raise ValueError(f"icp_iterations must be positive counts, got {self.icp_iterations}")


def sequence_depth_max(frames: list[Frame], cfg: Open3DDenseConfig) -> float:
    """The depth range of the peer, metres: ``cfg.depth_max`` if set, else ``min(cap, margin x percentile)`` of
    the valid (> 0, finite) depth of the first ``cfg.depth_max_frames`` frames, never below ``2 x depth_min``."""
    if cfg.depth_max is not None:
        return float(cfg.depth_max)
    d = np.concatenate([f.depth[np.isfinite(f.depth) & (f.depth > 0)] for f in frames[: max(cfg.depth_max_frames, 1)]])
    if d.size == 0:
        return float(cfg.depth_max_cap)
    auto = cfg.depth_max_margin * float(np.percentile(d, cfg.depth_max_percentile))
    return float(max(min(auto, cfg.depth_max_cap), 2 * cfg.depth_min))


@dataclass
class DenseResult:
    """The peer's output: camera-to-world ``poses [N, 4, 4]``, tracking seconds, frames whose ICP failed."""

    poses: np.ndarray
    seconds: float
    depth_max: float
    failed: list[int] = field(default_factory=list)


def track_dense(frames: list[Frame], cfg: Open3DDenseConfig, traj_path: Optional[str | Path] = None) -> DenseResult:
    """Run Open3D's dense SLAM over ``frames`` (one intrinsics, one resolution) on the CPU.

    ``traj_path``: also write the trajectory there in the TUM format (the frames' timestamps).
    Seconds count the loop only (frame conversion, tracking, fusion, raycast), not the import or the depth range.
    """
    import open3d as o3d
    import open3d.core as o3c

    slam = o3d.t.pipelines.slam
    depth_max = sequence_depth_max(frames, cfg)
    intr = frames[0].intrinsics
    H, W = frames[0].depth.shape
    K = o3c.Tensor(np.array([[intr.fx, 0, intr.cx], [0, intr.fy, intr.cy], [0, 0, 1]], np.float64))
    dev = o3c.Device("CPU:0")
    criteria = [o3d.t.pipelines.odometry.OdometryConvergenceCriteria(int(n)) for n in cfg.icp_iterations]
    method = o3d.t.pipelines.odometry.Method.PointToPlane
    scale = cfg.depth_scale

    T = np.eye(4)
    rel = np.eye(4)
    poses, failed = [], []
    # Open3D warns on every raycast as its range map grows, and of the raycast frame's unset colour: quiet
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        t0 = time.perf_counter()
        model = slam.Model(cfg.voxel_size, cfg.block_resolution, cfg.block_count, o3c.Tensor(T), dev)
        inp = slam.Frame(H, W, K, dev)
        ray = slam.Frame(H, W, K, dev)
        for k, f in enumerate(frames):
            depth = np.ascontiguousarray((f.depth * scale).astype(np.float32)[..., None])  # [H, W, 1] raw units
            inp.set_data_from_image("depth", o3d.t.geometry.Image(o3c.Tensor(depth)))
            if cfg.integrate_color:
                rgb = np.ascontiguousarray(f.rgb.astype(np.float32))  # [H, W, 3] in [0, 1] (float depth: float colour)
                inp.set_data_from_image("color", o3d.t.geometry.Image(o3c.Tensor(rgb)))
            if k > 0:
                step = None
                try:  # frame k against the model seen from frame k-1: T_{k-1 <- k}
                    r = model.track_frame_to_model(inp, ray, scale, depth_max, cfg.odometry_distance_thr, method,
                                                   criteria)
                    step = r.transformation.numpy()
                except RuntimeError:
                    pass
                if step is None or not np.all(np.isfinite(step)):
                    failed.append(k)
                    step = rel
                rel = step
                T = T @ rel
            poses.append(T.copy())
            model.update_frame_pose(k, o3c.Tensor(T))
            model.integrate(inp, scale, depth_max, cfg.trunc_voxel_multiplier)
            model.synthesize_model_frame(ray, scale, cfg.depth_min, depth_max, cfg.trunc_voxel_multiplier, False)
        seconds = time.perf_counter() - t0
    out = DenseResult(np.stack(poses), seconds, depth_max, failed)
    if traj_path is not None:
        write_trajectory(traj_path, Trajectory(np.array([f.timestamp for f in frames]), out.poses))
    return out
