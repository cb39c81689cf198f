"""A mesh of the static map: rendered depth and colour at the keyframe poses fused with Open3D's TSDF."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Iterable

import numpy as np
import torch

from dgslam.geometry.camera import Intrinsics
from dgslam.geometry.se3 import inverse, transform_points
from dgslam.render import render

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


def depth_spread(mapper, pose_c2w: Tensor, out) -> Tensor:
    """``[H, W]`` opacity-weighted standard deviation (metres) of the camera depths of the Gaussians blended at each pixel.

    ``out`` is the map's render at ``pose_c2w`` (its ``alpha``). The centres' camera z and z^2 are rendered as
    colours, so ``E[z] = sum w z / alpha`` and ``std = sqrt(E[z^2] - E[z]^2)``. Large where a pixel blends surfaces
    at different depths (silhouettes, where the expected depth is a "curtain" between foreground and background).
    """
    gmap = mapper.gmap
    T = inverse(pose_c2w.to(torch.float64)).to(device=gmap.device, dtype=gmap.dtype)
    z = transform_points(T, gmap.means.detach())[:, 2]
    cols = torch.stack([z, z * z, torch.zeros_like(z)], 1)
    rc = mapper.render_cfg
    zz = render(gmap, mapper.intr, T, background=torch.zeros(3, dtype=gmap.dtype, device=gmap.device),
                backend=rc.backend, near=rc.near, sh_degree=rc.sh_degree, colors=cols, detach_gaussians=True)
    a = out.alpha.clamp_min(1e-6)
    ez, ez2 = zz.color[0] / a, zz.color[1] / a
    return (ez2 - ez * ez).clamp_min(0.0).sqrt()


def rendered_views(mapper, keyframe_ids: Iterable[int], min_opacity: float, max_depth_std: float = 0.0):
    """Yield ``(color uint8 [H, W, 3], depth float32 [H, W], pose_c2w [4, 4])`` renders of the map at mapped keyframes.

    Pixels whose accumulated opacity is below ``min_opacity``, or (``max_depth_std > 0``) whose
    :func:`depth_spread` exceeds ``max_depth_std`` metres, get depth 0 (not fused).
    """
    for k in keyframe_ids:
        kf = mapper.keyframes[k]
        with torch.no_grad():
            out = mapper.render(kf.pose_c2w)
            ok = out.alpha >= min_opacity
            if max_depth_std > 0:
                ok &= depth_spread(mapper, kf.pose_c2w, out) <= max_depth_std
        color = (out.color.clamp(0, 1).permute(1, 2, 0).cpu().numpy() * 255 + 0.5).astype(np.uint8)
        depth = torch.where(ok, out.depth, torch.zeros_like(out.depth)).cpu().numpy()
        yield color, depth.astype(np.float32), kf.pose_c2w.numpy()
