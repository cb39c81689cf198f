"""A TSDF of the static scene beside the Gaussians, for frame-to-model point-to-plane tracking (KinectFusion's model).

Open3D's voxel-block grid (``open3d.t.geometry.VoxelBlockGrid``, CPU): each keyframe's depth is integrated at its
pose with the motion mask's dynamic pixels removed, and :meth:`StaticTSDF.view` ray-casts it from a pose into a
:class:`dgslam.geometry.point_plane.ModelView` (world vertices and normals). A surface needs ``weight_threshold``
integrations before it is cast, so a person seen once at each place does not enter the model.

Two conventions of Open3D's differ from the project's, both measured on an exactly ray-cast box room
(``tests/test_point_plane.py``): its integration samples a voxel's depth as if pixel ``u`` covered ``[u, u + 1)``
(the project's pixel centres are at integers), so it gets the principal point plus half a pixel; and its ray cast
reports surfaces half a voxel too far along every world axis, which is subtracted. Without either the model lies
about a voxel (1-2 cm) off the walls and a frame aligned to it moves by as much. And a cast that needs more of its
range-map fragments than it has allocated leaves part of the image empty and only then allocates them (a third of
the pixels, measured), so every view is cast twice (about 10 ms at 160 x 120).
"""
from __future__ import annotations

import dataclasses
import os
import tempfile
from dataclasses import dataclass
from typing import Optional

import numpy as np
import torch

from dgslam.geometry.camera import Intrinsics
from dgslam.geometry.point_plane import model_from_depth

Tensor = torch.Tensor
STATE_VERSION = 1


@dataclass
class TSDFConfig:
    voxel_size: float = 0.0058  # metres (Open3D's example: 3 m / 512)
    block_resolution: int = 16  # voxels per block side
    block_count: int = 40000  # initial hash-map capacity in blocks (it grows when needed)
    trunc_voxels: float = 8.0  # truncation distance in voxels
    depth_max: float = 4.0  # metres; readings beyond are not integrated, rays not cast further
    depth_min: float = 0.1  # metres; rays start here
    weight_threshold: float = 3.0  # integrations a voxel needs before the ray cast sees it


def _o3d():
    import open3d as o3d  # seconds to import: only when a TSDF is built

    return o3d


def _intrinsic(intr: Intrinsics, shift: float = 0.0):
    """Open3D's ``[3, 3]`` calibration, the principal point moved by ``shift`` pixels (module docstring)."""
    o3c = _o3d().core
    K = [[intr.fx, 0.0, intr.cx + shift], [0.0, intr.fy, intr.cy + shift], [0.0, 0.0, 1.0]]
    return o3c.Tensor(np.array(K), o3c.float64)


class StaticTSDF:
    """The static scene's TSDF (module docstring); ``integrated``: the frames integrated so far."""

    def __init__(self, cfg: TSDFConfig):
        self.cfg = cfg
        self.grid = None
        self.integrated = 0

    def _new_grid(self):
        o3d = _o3d()
        o3c = o3d.core
        c = self.cfg
        return o3d.t.geometry.VoxelBlockGrid(["tsdf", "weight"], [o3c.float32, o3c.float32], [[1], [1]], c.voxel_size,
                                             c.block_resolution, c.block_count, o3c.Device("CPU:0"))

    def integrate(self, depth: Tensor, static: Tensor, intr: Intrinsics, pose_c2w: Tensor) -> None:
        """Integrate ``depth [H, W]`` (metres, 0 invalid) where ``static [H, W]`` is True, seen with ``intr`` from
        camera-to-world ``pose_c2w [4, 4]``."""
        o3d = _o3d()
        o3c = o3d.core
        if self.grid is None:
            self.grid = self._new_grid()
        d = depth.detach().cpu().to(torch.float32).clone()
        d[~static.cpu()] = 0.0
        img = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(d.numpy())))
        K = _intrinsic(intr, 0.5)
        E = o3c.Tensor(np.linalg.inv(pose_c2w.detach().cpu().to(torch.float64).numpy()), o3c.float64)
        c = self.cfg
        blocks = self.grid.compute_unique_block_coordinates(img, K, E, 1.0, c.depth_max, c.trunc_voxels)
        self.grid.integrate(blocks, img, K, E, 1.0, c.depth_max, c.trunc_voxels)
        self.integrated += 1

    def view(self, intr: Intrinsics, pose_c2w: Tensor, max_step: float):
        """The model ray-cast from camera-to-world ``pose_c2w`` at ``intr``'s size, as a
        :class:`dgslam.geometry.point_plane.ModelView` (float64, world frame); None while nothing is integrated."""
        if self.grid is None or self.integrated == 0:
            return None
        o3c = _o3d().core
        c = self.cfg
        P = pose_c2w.detach().cpu().to(torch.float64)
        E = o3c.Tensor(np.linalg.inv(P.numpy()), o3c.float64)
        for _ in range(2):  # the first cast after the grid grew is incomplete (module docstring)
            out = self.grid.ray_cast(self.grid.hashmap().key_tensor(), _intrinsic(intr), E, intr.width, intr.height,
                                     ["depth"], 1.0, c.depth_min, c.depth_max, c.weight_threshold, c.trunc_voxels, 8)
        depth = torch.from_numpy(out["depth"].numpy()[..., 0].astype(np.float64))
        depth[~torch.isfinite(depth)] = 0.0
        view = model_from_depth(depth, depth > 0, intr, P, max_step)
        return dataclasses.replace(view, vertices=view.vertices - 0.5 * c.voxel_size)

    def state_dict(self) -> dict:
        """The grid as the bytes of Open3D's npz (None while empty) and the count."""
        blob: Optional[bytes] = None
        if self.grid is not None:
            fd, path = tempfile.mkstemp(suffix=".npz")
            os.close(fd)
            try:
                self.grid.save(path)
                with open(path, "rb") as f:
                    blob = f.read()
            finally:
                os.unlink(path)
        return {"version": STATE_VERSION, "grid": blob, "integrated": self.integrated}

    def load_state_dict(self, state: dict) -> None:
        if state.get("version") != STATE_VERSION:
            raise ValueError(f"TSDF state version {state.get('version')}, this dgslam reads {STATE_VERSION}")
        self.integrated = int(state["integrated"])
        self.grid = None
        if state["grid"] is not None:
            fd, path = tempfile.mkstemp(suffix=".npz")
            try:
                with os.fdopen(fd, "wb") as f:
                    f.write(state["grid"])
                self.grid = _o3d().t.geometry.VoxelBlockGrid.load(path)
            finally:
                os.unlink(path)

