"""Ray-cast renderer (Open3D ``RaycastingScene`` on the CPU): depth, object labels and shaded colour.

The static room is one scene built once; the moving parts of a frame are a second, small scene
built per frame. A pixel sees a moving object exactly where the moving scene's hit is nearer.
Rays are ``R_wc K^-1 [u, v, 1]``, so the hit distance ``t`` is the camera-z depth.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dgslam.data.synthetic.actors import KIND_STATIC, Part
from dgslam.data.synthetic.mesh import Mesh, concat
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
        rgb: ``[H, W, 3]`` float32 shaded colour in [0, 1] (zeros when rendered with ``shade=False``).
        normal: ``[H, W, 3]`` float32 world normal of the hit triangle (sign as stored; zeros where nothing is hit).
        material: ``[H, W]`` int64 material id of the hit surface (0 where nothing is hit).
        ray_dir: ``[H, W, 3]`` float32 world ray direction (camera-z component 1, so ``|ray_dir|`` = range / depth).
    """

    depth: np.ndarray
    kind: np.ndarray
    instance: np.ndarray
    rgb: np.ndarray
    normal: np.ndarray | None = None
    material: np.ndarray | None = None
    ray_dir: np.ndarray | None = None


@dataclass
class Band:
    """Rows ``[r0, r1)`` of a view whose moving objects are ``dynamic`` (one instant);
    ``poses [K, 4, 4]`` camera-to-world poses those rows are seen from (first and last row under a rolling shutter)."""

    r0: int
    r1: int
    dynamic: DynamicGeometry | None
    poses: np.ndarray
    key: int = -1  # with a DynamicScenes: the index of this band's instant in it (dynamic/poses then unused)


COPY_SPACING = 60.0  # metres between the copies of a DynamicScenes (more than twice any room's diagonal)
COPY_REACH = 25.0  # metres; a hit farther than this along a ray of a copy belongs to another copy (a miss)


class DynamicScenes:
    """The moving parts at several instants in one ray-casting scene (one acceleration structure).

    Copy ``k`` is moved by ``offset[k]`` (a grid cell ``COPY_SPACING`` apart); a ray meant for instant ``k``
    is moved by the same offset, so the nearest hit within ``COPY_REACH`` is the hit on copy ``k``.
    """

    def __init__(self, geometries: list[DynamicGeometry]):
        self.count = len(geometries)
        n = max(len(geometries), 1)
        side = int(np.ceil(n ** (1 / 3)))
        cells = np.stack(np.meshgrid(np.arange(side), np.arange(side), np.arange(side), indexing="ij"), -1).reshape(-1, 3)[:n]
        self.offset = (cells - (side - 1) / 2) * COPY_SPACING  # centred, so coordinates stay small (float32)
        mesh, _ = concat([g.mesh for g in geometries])
        self.tri_start = np.concatenate([[0], np.cumsum([len(g.mesh.triangles) for g in geometries], dtype=np.int64)]).astype(np.int64)
        self._scene = None
        if len(mesh.vertices):
            # all instants as one geometry (triangles index the concatenated vertices and texture coordinates)
            self.merged = DynamicGeometry(
                mesh, np.concatenate([g.tex for g in geometries]), np.concatenate([g.material for g in geometries]),
                np.concatenate([g.kind for g in geometries]), np.concatenate([g.instance for g in geometries]),
            )  # fmt: skip
            shift = np.repeat(self.offset[: len(geometries)], [len(g.mesh.vertices) for g in geometries], 0)
            self._scene = _scene(Mesh(mesh.vertices + shift, mesh.triangles))

    def cast(self, rays: np.ndarray, key: np.ndarray) -> dict:
        """Rays ``[N, 6]`` meant for instants ``key [N]`` -> ``t`` (inf = miss), primitive ids of ``merged``, uvs, normals."""
        import open3d as o3d  # seconds to import: only when a sequence is rendered, not with dgslam.data

        N = len(rays)
        if self._scene is None or N == 0:
            return {"t": np.full(N, np.inf, np.float32), "prim": np.zeros(N, np.int64), "uv": np.zeros((N, 2), np.float32), "normal": np.zeros((N, 3), np.float32)}
        moved = rays.astype(np.float32, copy=True)
        moved[:, :3] += self.offset[key].astype(np.float32)
        h = self._scene.cast_rays(o3d.core.Tensor(moved))
        t = h["t_hit"].numpy().reshape(-1).copy()
        prim = h["primitive_ids"].numpy().reshape(-1).astype(np.int64)
        ok = np.isfinite(t) & (t <= COPY_REACH)
        ok &= (prim >= self.tri_start[key]) & (prim < self.tri_start[key + 1])
        t[~ok] = np.inf
        return {"t": t, "prim": np.where(ok, prim, 0), "uv": h["primitive_uvs"].numpy().reshape(-1, 2), "normal": h["primitive_normals"].numpy().reshape(-1, 3)}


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


def project(points: np.ndarray, T_wc: np.ndarray, intr: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """World points ``[N, 3]`` -> (pixel coords ``[N, 2]``, camera depth ``[N]``) in the camera ``T_wc``."""
    pc = (points - T_wc[:3, 3]) @ T_wc[:3, :3]
    z = pc[:, 2]
    zs = np.where(np.abs(z) > 1e-9, z, 1e-9)
    uv = np.stack([intr.fx * pc[:, 0] / zs + intr.cx, intr.fy * pc[:, 1] / zs + intr.cy], 1)
    return uv, z


def _screen_box(vertices: np.ndarray, T_wc: np.ndarray, intr: Intrinsics, margin: int = 2):
    """Pixel rectangle ``(u0, u1, v0, v1)`` (end exclusive) that holds the projection of ``vertices``; None if off screen."""
    uv, z = project(vertices, T_wc, intr)
    if (z <= 1e-3).any():
        if (z > 1e-3).any():
            return 0, intr.width, 0, intr.height  # straddles the camera plane: cast everything
        return None
    u, v = uv[:, 0], uv[:, 1]
    u0, u1 = int(np.floor(u.min())) - margin, int(np.ceil(u.max())) + margin + 1
    v0, v1 = int(np.floor(v.min())) - margin, int(np.ceil(v.max())) + margin + 1
    u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, intr.width), min(v1, intr.height)
    if u0 >= u1 or v0 >= v1:
        return None
    return u0, u1, v0, v1


def _scene(mesh: Mesh) -> o3d.t.geometry.RaycastingScene:
    import open3d as o3d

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

    def render(self, T_wc: np.ndarray, intr: Intrinsics, dynamic: DynamicGeometry | None = None, shade: bool = True) -> RenderOutput:
        """Noise-free render from camera-to-world pose ``T_wc [4, 4]``; ``dynamic`` = the moving parts (or None)."""
        rays = camera_rays(T_wc, intr, self.directions(intr))
        return self.render_rays(rays, intr, [Band(0, intr.height, dynamic, T_wc[None])], shade)

    def directions(self, intr: Intrinsics) -> np.ndarray:
        """Camera-frame pixel directions ``[H, W, 3]`` of ``intr`` (cached)."""
        key = (intr.fx, intr.fy, intr.cx, intr.cy, intr.width, intr.height)
        if key not in self._dirs:
            self._dirs[key] = pixel_directions(intr)
        return self._dirs[key]

    def render_rays(
        self, rays: np.ndarray, intr: Intrinsics, bands: list[Band], shade: bool = True, static_colour=None, origin: tuple[int, int] = (0, 0),
        scenes: DynamicScenes | None = None, columns: tuple[int, int] | None = None,
    ) -> RenderOutput:
        """Noise-free render of the world rays ``rays [h, w, 6]`` (origin, direction with camera-z component 1).

        The rays are the pixels of a window of ``intr``'s image whose top-left pixel is ``origin = (u0, v0)``
        (the whole image by default). ``bands`` split the rows (image row numbers) by the instant their moving
        objects are taken at (a global-shutter view has one band of all rows); ``static_colour(points [N, 3])
        -> (rgb [N, 3], ok [N])`` may supply the colour of static hits (a reprojection cache); pixels it
        declines are shaded here. With ``scenes``, every band's moving parts are its ``key`` in it and are cast
        in one call over the image columns ``columns = (u0, u1)`` (all when None).
        """
        import open3d as o3d

        H, W = rays.shape[:2]
        ou, ov = origin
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

        def take_nearer(pix, td, dp, uv, dn, dynamic):
            """Let the moving parts' hits ``td`` at pixels ``pix`` replace the static ones they are in front of."""
            hit = np.flatnonzero(np.isfinite(td))  # most rays miss the moving parts: compare only the hits
            pix, td, dp, uv, dn = pix[hit], td[hit], dp[hit], uv[hit], dn[hit]
            near_sub = ~valid[pix] | (td < np.where(valid[pix], t[pix], np.inf))
            if not near_sub.any():
                return
            near = pix[near_sub]
            td = td[near_sub]
            dp = dp[near_sub].astype(np.int64)
            uv = uv[near_sub]
            tri = dynamic.mesh.triangles[dp]
            w0 = (1 - uv[:, 0] - uv[:, 1])[:, None]
            tex[near] = w0 * dynamic.tex[tri[:, 0]] + uv[:, :1] * dynamic.tex[tri[:, 1]] + uv[:, 1:] * dynamic.tex[tri[:, 2]]
            t[near] = td
            pts[near] = flat[near, :3] + td[:, None] * flat[near, 3:]
            nrm[near] = dn[near_sub]
            material[near] = dynamic.material[dp]
            kind[near] = dynamic.kind[dp]
            instance[near] = dynamic.instance[dp]
            valid[near] = True

        if scenes is not None:
            c0, c1 = (0, W) if columns is None else (max(columns[0] - ou, 0), min(columns[1] - ou, W))
            groups = [b for b in bands if b.key >= 0 and c1 > c0]
            if groups:  # the bands' rows within columns [c0, c1), row-major (bands cover the rows in order)
                r0, r1 = groups[0].r0 - ov, groups[-1].r1 - ov
                pix = (np.arange(r0, r1)[:, None] * W + np.arange(c0, c1)[None]).reshape(-1)
                key = np.repeat(np.concatenate([np.full(b.r1 - b.r0, b.key, np.int64) for b in groups]), c1 - c0)
                dh = scenes.cast(rays[r0:r1, c0:c1].reshape(-1, 6), key)
                take_nearer(pix, dh["t"], dh["prim"], dh["uv"], dh["normal"], scenes.merged)
            bands = []
        for band in bands:
            dynamic = band.dynamic
            box = None
            if dynamic is not None and len(dynamic.mesh.triangles):
                boxes = [_screen_box(dynamic.mesh.vertices, T, intr) for T in band.poses]
                boxes = [b for b in boxes if b is not None]
                if boxes:
                    box = (
                        max(min(b[0] for b in boxes), ou) - ou, min(max(b[1] for b in boxes), ou + W) - ou,
                        max(min(b[2] for b in boxes), band.r0, ov) - ov, min(max(b[3] for b in boxes), band.r1, ov + H) - ov,
                    )  # fmt: skip
                    if box[0] >= box[1] or box[2] >= box[3]:
                        box = None
            if box is None:
                continue
            u0, u1, v0, v1 = box
            sub = np.ascontiguousarray(rays[v0:v1, u0:u1])
            dh = _scene(dynamic.mesh).cast_rays(o3d.core.Tensor(sub))
            pix = (np.arange(v0, v1)[:, None] * W + np.arange(u0, u1)[None]).reshape(-1)
            take_nearer(
                pix, dh["t_hit"].numpy().reshape(-1), dh["primitive_ids"].numpy().reshape(-1),
                dh["primitive_uvs"].numpy().reshape(-1, 2), dh["primitive_normals"].numpy().reshape(-1, 3), dynamic,
            )  # fmt: skip
        rgb = np.zeros((H * W, 3), np.float32)
        if shade:
            todo = valid
            if static_colour is not None:
                stat = np.flatnonzero(valid & (kind == KIND_STATIC))
                col, ok = static_colour(pts[stat])
                rgb[stat[ok]] = col[ok]
                todo = valid.copy()
                todo[stat[ok]] = False
            if todo.all():  # the usual case inside a closed room: no boolean-mask copies
                rgb = self._shade(tex, material, pts, nrm)
            elif todo.any():
                rgb[todo] = self._shade(tex[todo], material[todo], pts[todo], nrm[todo])
        depth = np.where(valid, t, 0).astype(np.float32)
        nrm = np.where(valid[:, None], nrm, 0).astype(np.float32)
        material = np.where(valid, material, 0)
        return RenderOutput(
            depth.reshape(H, W), kind.reshape(H, W), instance.reshape(H, W), rgb.reshape(H, W, 3),
            nrm.reshape(H, W, 3), material.reshape(H, W), rays[..., 3:],
        )  # fmt: skip
