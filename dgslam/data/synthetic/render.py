"""Ray-cast renderer (Open3D ``RaycastingScene`` on the CPU): depth, object labels and shaded colour.

The static room is one scene built once; the moving parts of a frame are a second, small scene
built per frame. A pixel sees a moving object exactly where the moving scene's hit is nearer.
Rays are ``R_wc K^-1 [u, v, 1]``, so the hit distance ``t`` is the camera-z depth.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

from dgslam.data.synthetic.actors import KIND_STATIC, Part
from dgslam.data.synthetic.mesh import Mesh
from dgslam.data.synthetic.scene import StaticScene
from dgslam.data.synthetic.texture import Materials, SolidTexture
from dgslam.geometry.camera import Intrinsics

AMBIENT = 0.35  # share of light reaching every surface
DIFFUSE = 0.8  # Lambertian share of the ceiling light (two-sided, view independent: no specular)


@dataclass
class DynamicGeometry:
    """Moving parts of one frame merged in world coordinates.

    Attributes:
        mesh: world-space mesh, ``F`` triangles.
        tex: ``[V, 3]`` texture coordinates (rest pose + part offset) per vertex.
        material: ``[F]`` material ids.
        kind: ``[F]`` KIND_* of the actor.
        instance: ``[F]`` actor index (1-based; 0 = static).
    """

    mesh: Mesh
    tex: np.ndarray
    material: np.ndarray
    kind: np.ndarray
    instance: np.ndarray


def merge_parts(actor_parts: list[tuple[int, int, list[Part]]]) -> DynamicGeometry:
    """``[(kind, instance, parts), ...]`` -> one :class:`DynamicGeometry`."""
    V, F, tex, mat, kind, inst = [], [], [], [], [], []
    off = 0
    for k, i, parts in actor_parts:
        for p in parts:
            v = p.mesh.vertices
            V.append(v @ p.pose[:3, :3].T + p.pose[:3, 3])
            tex.append(v + p.tex_offset)
            F.append(p.mesh.triangles + off)
            n = len(p.mesh.triangles)
            mat.append(np.full(n, p.material))
            kind.append(np.full(n, k))
            inst.append(np.full(n, i))
            off += len(v)
    if not V:
        z3 = np.zeros((0, 3))
        zi = np.zeros(0, np.int64)
        return DynamicGeometry(Mesh(z3, np.zeros((0, 3), np.int64)), z3, zi, zi, zi)
    return DynamicGeometry(Mesh(np.concatenate(V), np.concatenate(F)), np.concatenate(tex), np.concatenate(mat), np.concatenate(kind), np.concatenate(inst))


@dataclass
class RenderOutput:
    """Noise-free render of one view.

    Attributes:
        depth: ``[H, W]`` float32 camera-z metres (0 where no surface is hit).
        kind: ``[H, W]`` int8 KIND_* of the nearest surface (-1 = none).
        instance: ``[H, W]`` int32 actor index (0 = static or none).
        rgb: ``[H, W, 3]`` float32 shaded colour in [0, 1].
    """

    depth: np.ndarray
    kind: np.ndarray
    instance: np.ndarray
    rgb: np.ndarray


def pixel_directions(intr: Intrinsics) -> np.ndarray:
    """Camera-frame ray directions ``[H, W, 3]`` float32 ``((u - cx) / fx, (v - cy) / fy, 1)`` at pixel centres."""
    u, v = np.meshgrid(np.arange(intr.width, dtype=np.float64), np.arange(intr.height, dtype=np.float64))
    return np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], -1).astype(np.float32)


def camera_rays(T_wc: np.ndarray, intr: Intrinsics, dirs: np.ndarray | None = None) -> np.ndarray:
    """World rays ``[H, W, 6]`` (origin, direction with camera-z component 1) for every pixel centre."""
    d = pixel_directions(intr) if dirs is None else dirs
    R = T_wc[:3, :3].astype(np.float32)
    rays = np.empty(d.shape[:2] + (6,), np.float32)
    rays[..., :3] = T_wc[:3, 3]
    for i in range(3):
        rays[..., 3 + i] = d[..., 0] * R[i, 0] + d[..., 1] * R[i, 1] + d[..., 2] * R[i, 2]
    return rays


def _screen_box(vertices: np.ndarray, T_wc: np.ndarray, intr: Intrinsics, margin: int = 2):
    """Pixel rectangle ``(u0, u1, v0, v1)`` (end exclusive) that holds the projection of ``vertices``; None if off screen."""
    R, t = T_wc[:3, :3], T_wc[:3, 3]
    pc = (vertices - t) @ R  # world -> camera
    if (pc[:, 2] <= 1e-3).any():
        if (pc[:, 2] > 1e-3).any():
            return 0, intr.width, 0, intr.height  # straddles the camera plane: cast everything
        return None
    u = intr.fx * pc[:, 0] / pc[:, 2] + intr.cx
    v = intr.fy * pc[:, 1] / pc[:, 2] + intr.cy
    u0, u1 = int(np.floor(u.min())) - margin, int(np.ceil(u.max())) + margin + 1
    v0, v1 = int(np.floor(v.min())) - margin, int(np.ceil(v.max())) + margin + 1
    u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, intr.width), min(v1, intr.height)
    if u0 >= u1 or v0 >= v1:
        return None
    return u0, u1, v0, v1


def _scene(mesh: Mesh) -> o3d.t.geometry.RaycastingScene:
    sc = o3d.t.geometry.RaycastingScene()
    if len(mesh.triangles):
        sc.add_triangles(mesh.vertices.astype(np.float32), mesh.triangles.astype(np.uint32))
    return sc


class Renderer:
    """Renders the static room plus optional moving parts from camera-to-world poses."""

    def __init__(self, static: StaticScene, materials: Materials, texture: SolidTexture, light: np.ndarray):
        self.static = static
        self.materials = materials
        self.texture = texture
        self.light = np.asarray(light, np.float32)  # [3] world position of the ceiling light
        self._scene = _scene(static.mesh)
        self._dirs: dict = {}  # pixel direction grids per intrinsics

    def _shade(self, tex: np.ndarray, material: np.ndarray, pts: np.ndarray, nrm: np.ndarray) -> np.ndarray:
        """Albedo times ambient + two-sided Lambert from the ceiling light -> ``[N, 3]`` in [0, 1]."""
        albedo = self.texture.albedo(tex, material, self.materials)
        to_light = self.light - pts
        dist = np.sqrt((to_light * to_light).sum(1))
        lam = np.abs((nrm * to_light).sum(1)) / np.maximum(dist, 1e-6)
        shade = AMBIENT + DIFFUSE * lam / (1 + 0.04 * dist * dist)
        return np.clip(albedo * shade[:, None], 0, 1)

    def render(self, T_wc: np.ndarray, intr: Intrinsics, dynamic: DynamicGeometry | None = None) -> RenderOutput:
        """Noise-free render from camera-to-world pose ``T_wc [4, 4]``; ``dynamic`` = the moving parts (or None)."""
        key = (intr.fx, intr.fy, intr.cx, intr.cy, intr.width, intr.height)
        if key not in self._dirs:
            self._dirs[key] = pixel_directions(intr)
        rays = camera_rays(T_wc, intr, self._dirs[key])
        H, W = rays.shape[:2]
        hit = self._scene.cast_rays(o3d.core.Tensor(rays))
        t = hit["t_hit"].numpy().reshape(-1)
        prim = hit["primitive_ids"].numpy().reshape(-1)
        nrm = hit["primitive_normals"].numpy().reshape(-1, 3)
        valid = np.isfinite(t)
        kind = np.where(valid, KIND_STATIC, -1).astype(np.int8)
        instance = np.zeros(H * W, np.int32)
        flat = rays.reshape(-1, 6)
        t0 = np.where(valid, t, 0)
        tex = flat[:, :3] + t0[:, None] * flat[:, 3:]  # static texture coordinates = world point
        pts = tex.copy()
        material = self.static.material[np.where(valid, prim, 0)]
        box = None
        if dynamic is not None and len(dynamic.mesh.triangles):
            box = _screen_box(dynamic.mesh.vertices, T_wc, intr)
        if box is not None:
            u0, u1, v0, v1 = box
            sub = np.ascontiguousarray(rays[v0:v1, u0:u1])
            dh = _scene(dynamic.mesh).cast_rays(o3d.core.Tensor(sub))
            pix = (np.arange(v0, v1)[:, None] * W + np.arange(u0, u1)[None]).reshape(-1)
            td = dh["t_hit"].numpy().reshape(-1)
            near_sub = np.isfinite(td) & (~valid[pix] | (td < np.where(valid[pix], t[pix], np.inf)))
            if near_sub.any():
                near = pix[near_sub]
                td = td[near_sub]
                dp = dh["primitive_ids"].numpy().reshape(-1)[near_sub].astype(np.int64)
                uv = dh["primitive_uvs"].numpy().reshape(-1, 2)[near_sub]
                tri = dynamic.mesh.triangles[dp]
                w0 = (1 - uv[:, 0] - uv[:, 1])[:, None]
                tex[near] = w0 * dynamic.tex[tri[:, 0]] + uv[:, :1] * dynamic.tex[tri[:, 1]] + uv[:, 1:] * dynamic.tex[tri[:, 2]]
                t[near] = td
                pts[near] = flat[near, :3] + td[:, None] * flat[near, 3:]
                nrm[near] = dh["primitive_normals"].numpy().reshape(-1, 3)[near_sub]
                material[near] = dynamic.material[dp]
                kind[near] = dynamic.kind[dp]
                instance[near] = dynamic.instance[dp]
                valid[near] = True
        rgb = np.zeros((H * W, 3), np.float32)
        if valid.all():  # the usual case inside a closed room: no boolean-mask copies
            rgb = self._shade(tex, material, pts, nrm)
        elif valid.any():
            rgb[valid] = self._shade(tex[valid], material[valid], pts[valid], nrm[valid])
        depth = np.where(valid, t, 0).astype(np.float32)
        return RenderOutput(depth.reshape(H, W), kind.reshape(H, W), instance.reshape(H, W), rgb.reshape(H, W, 3))
