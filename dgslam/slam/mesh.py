"""A mesh of the static map: rendered depth and colour at the keyframe poses fused with Open3D's TSDF."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Iterable

import numpy as np
import torch

from dgslam.geometry.camera import Intrinsics

Tensor = torch.Tensor


def fuse_tsdf(views: Iterable[tuple[np.ndarray, np.ndarray, np.ndarray]], intr: Intrinsics, voxel: float,
              trunc: float, depth_max: float):
    """Fuse ``(color [H, W, 3] uint8, depth [H, W] float32 metres (0 = none), pose_c2w [4, 4])`` views into a mesh.

    Returns an ``open3d.geometry.TriangleMesh`` (vertex colours), in the world frame of the poses.
    """
    import open3d as o3d

    vol = o3d.pipelines.integration.ScalableTSDFVolume(
        voxel_length=float(voxel), sdf_trunc=float(trunc), color_type=o3d.pipelines.integration.TSDFVolumeColorType.RGB8
    )
    cam = o3d.camera.PinholeCameraIntrinsic(intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy)
    for color, depth, pose in views:
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(np.ascontiguousarray(color)), o3d.geometry.Image(np.ascontiguousarray(depth, np.float32)),
            depth_scale=1.0, depth_trunc=float(depth_max), convert_rgb_to_intensity=False,
        )
        vol.integrate(rgbd, cam, np.linalg.inv(np.asarray(pose, np.float64)))
    mesh = vol.extract_triangle_mesh()
    mesh.compute_vertex_normals()
    return mesh


def write_mesh_atomic(mesh, path: str | os.PathLike) -> None:
    """Write an Open3D mesh atomically (temp file with the same suffix, so Open3D picks the format, then rename)."""
    import open3d as o3d

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix="." + path.stem + ".", suffix=path.suffix)
    os.close(fd)
    try:
        if not o3d.io.write_triangle_mesh(tmp, mesh):
            raise IOError(f"open3d could not write the mesh {path}")
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def rendered_views(mapper, keyframe_ids: Iterable[int], min_opacity: float):
    """Yield ``(color uint8 [H, W, 3], depth float32 [H, W], pose_c2w [4, 4])`` renders of the map at mapped keyframes.

    Pixels whose accumulated opacity is below ``min_opacity`` get depth 0 (not fused).
    """
    for k in keyframe_ids:
        kf = mapper.keyframes[k]
        with torch.no_grad():
            out = mapper.render(kf.pose_c2w)
        color = (out.color.clamp(0, 1).permute(1, 2, 0).cpu().numpy() * 255 + 0.5).astype(np.uint8)
        depth = torch.where(out.alpha >= min_opacity, out.depth, torch.zeros_like(out.depth)).cpu().numpy()
        yield color, depth.astype(np.float32), kf.pose_c2w.numpy()
