"""Reconstruction metrics as NICE-SLAM computes them: accuracy, completion (cm) and completion ratio (%).

Points are sampled from the reconstructed mesh's surface and from the ground truth (a mesh: surface samples; a point
cloud: a random subset), ``n_points`` each (default 200,000), with a fixed seed.

* accuracy: mean distance from each reconstructed sample to the nearest ground-truth sample (cm);
* completion: mean distance from each ground-truth sample to the nearest reconstructed sample (cm);
* completion ratio: percentage of ground-truth samples with a reconstructed sample within ``ratio_threshold``
  (5 cm).
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from dgslam.eval.ate import match_trajectories

N_POINTS = 200_000
RATIO_THRESHOLD = 0.05  # metres


@dataclass
class ReconResult:
    """Accuracy / completion in centimetres, completion ratio in percent, and the sample counts."""

    accuracy_cm: float
    completion_cm: float
    completion_ratio: float
    n_mesh: int
    n_gt: int
    ratio_threshold_m: float

    def to_json(self) -> dict:
        return {
            "acc_cm": self.accuracy_cm, "comp_cm": self.completion_cm, "comp_ratio": self.completion_ratio,
            "n_mesh": self.n_mesh, "n_gt": self.n_gt, "ratio_threshold_m": self.ratio_threshold_m,
        }  # fmt: skip

    def table(self) -> str:
        return (
            "reconstruction (NICE-SLAM protocol)\n"
            f"  accuracy          {self.accuracy_cm:8.3f} cm\n"
            f"  completion        {self.completion_cm:8.3f} cm\n"
            f"  completion ratio  {self.completion_ratio:8.2f} % (< {self.ratio_threshold_m * 100:g} cm)\n"
            f"  samples           {self.n_mesh} mesh / {self.n_gt} ground truth"
        )


def first_pose_alignment(gt, est, max_dt: float = 0.02) -> np.ndarray:
    """``[4, 4]`` rigid map of the estimate's world onto the ground truth's: ``T_gt(first) @ T_est(first)^-1``.

    ``gt``, ``est``: :class:`dgslam.eval.Trajectory`; the first pair associated by timestamp is used. A SLAM run's
    world is its first camera, so this is how its map is placed in the ground-truth frame (the ATE's position-only
    alignment leaves the rotation ill-determined on short trajectories).
    """
    m = match_trajectories(gt, est, max_dt)
    if len(m.gt) == 0:
        raise ValueError("no estimated pose matches a ground-truth pose in time")
    return m.gt.poses[0] @ np.linalg.inv(m.est.poses[0])


def observed_points(points: np.ndarray, depths, poses_c2w, intr, tolerance: float = 0.05) -> np.ndarray:
    """``[M] bool``: ground-truth points seen in at least one view (in the frustum, sensor depth within ``tolerance`` m).

    ``depths``: iterable of ``[H, W]`` metres (0 invalid) with camera-to-world ``poses_c2w [4, 4]`` (ground truth) and
    pinhole ``intr``. Nearest-pixel lookup. As NICE-SLAM culls its ground truth to what the cameras saw: a
    reconstruction is not blamed for surfaces no frame observed.
    """
    seen = np.zeros(len(points), dtype=bool)
    for depth, pose in zip(depths, poses_c2w):
        T = np.linalg.inv(np.asarray(pose, np.float64))
        pc = points @ T[:3, :3].T + T[:3, 3]
        z = pc[:, 2]
        zs = np.where(z > 1e-6, z, 1.0)
        u = np.round(intr.fx * pc[:, 0] / zs + intr.cx).astype(np.int64)
        v = np.round(intr.fy * pc[:, 1] / zs + intr.cy).astype(np.int64)
        H, W = depth.shape
        ok = (z > 1e-6) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
        d = np.zeros(len(points))
        d[ok] = depth[v[ok], u[ok]]
        seen |= ok & (d > 0) & (np.abs(d - z) < tolerance)
    return seen


def sample_geometry(path: str | os.PathLike, n: int, seed: int) -> np.ndarray:
    """``[n', 3]`` points from a mesh surface (area-uniform) or a point cloud (random subset when larger than ``n``).

    Raises:
        ValueError: a missing or empty file, naming it.
    """
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"geometry file not found: {path}")
    geom = trimesh.load(str(path), process=False)
    if isinstance(geom, trimesh.Scene):
        geom = geom.dump(concatenate=True)
    rng = np.random.default_rng(seed)
    if isinstance(geom, trimesh.Trimesh) and len(geom.faces) > 0:
        return sample_mesh_surface(np.asarray(geom.vertices), np.asarray(geom.faces), n, rng)
    pts = np.asarray(getattr(geom, "vertices", np.zeros((0, 3))), dtype=np.float64)
    if len(pts) == 0:
        raise ValueError(f"{path}: no points or faces in the file")
    if len(pts) > n:
        pts = pts[rng.choice(len(pts), n, replace=False)]
    return pts


def sample_mesh_surface(vertices: np.ndarray, faces: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """``[n, 3]`` points uniform by area on the triangles ``faces [F, 3]`` of ``vertices [V, 3]``."""
    tri = vertices[faces]  # [F, 3, 3]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    if area.sum() <= 0:
        raise ValueError("the mesh has zero surface area")
    f = rng.choice(len(faces), n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tri[f]
    return t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])


def recon_metrics_points(rec: np.ndarray, gt: np.ndarray, ratio_threshold: float = RATIO_THRESHOLD) -> ReconResult:
    """Metrics between sample sets ``rec [N, 3]`` and ``gt [M, 3]`` (metres)."""
    if len(rec) == 0 or len(gt) == 0:
        raise ValueError(f"recon metrics need points on both sides (got {len(rec)} reconstructed, {len(gt)} ground truth)")
    d_acc, _ = cKDTree(gt).query(rec, k=1)
    d_comp, _ = cKDTree(rec).query(gt, k=1)
    return ReconResult(
        accuracy_cm=float(d_acc.mean() * 100), completion_cm=float(d_comp.mean() * 100),
        completion_ratio=float((d_comp < ratio_threshold).mean() * 100), n_mesh=len(rec), n_gt=len(gt),
        ratio_threshold_m=ratio_threshold,
    )  # fmt: skip


def recon_metrics(mesh_path: str | os.PathLike, gt_path: str | os.PathLike, n_points: int = N_POINTS,
                  ratio_threshold: float = RATIO_THRESHOLD, seed: int = 0,
                  transform: np.ndarray | None = None) -> ReconResult:
    """Accuracy / completion / completion ratio of the mesh at ``mesh_path`` against ``gt_path`` (mesh or point cloud).

    ``transform``: optional ``[4, 4]`` applied to the mesh's samples first (e.g. the ATE alignment that maps the
    SLAM world frame, whose origin is the first camera, into the ground truth's frame).
    """
    rec = sample_geometry(mesh_path, n_points, seed)
    if transform is not None:
        T = np.asarray(transform, np.float64)
        rec = rec @ T[:3, :3].T + T[:3, 3]
    gt = sample_geometry(gt_path, n_points, seed + 1)
    return recon_metrics_points(rec, gt, ratio_threshold)
