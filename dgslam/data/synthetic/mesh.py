"""Triangle-mesh primitives (numpy) and deterministic binary PLY writers.

A :class:`Mesh` holds ``vertices [V, 3]`` float64 metres and ``triangles [F, 3]`` int64.
Primitives are built in a local frame and placed with a 4 x 4 transform.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dgslam.utils.io import write_bytes_atomic


@dataclass
class Mesh:
    vertices: np.ndarray  # [V, 3] metres
    triangles: np.ndarray  # [F, 3] vertex indices

    def transformed(self, T: np.ndarray) -> "Mesh":
        """Apply the 4 x 4 rigid (or affine) transform ``T`` to the vertices."""
        return Mesh(self.vertices @ T[:3, :3].T + T[:3, 3], self.triangles)


def concat(meshes: list[Mesh]) -> tuple[Mesh, np.ndarray]:
    """Merge meshes -> (mesh, ``part [F]`` index of the source mesh of every triangle)."""
    verts, tris, part = [], [], []
    off = 0
    for i, m in enumerate(meshes):
        verts.append(m.vertices)
        tris.append(m.triangles + off)
        part.append(np.full(len(m.triangles), i, np.int64))
        off += len(m.vertices)
    if not meshes:
        return Mesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64)), np.zeros(0, np.int64)
    return Mesh(np.concatenate(verts), np.concatenate(tris)), np.concatenate(part)


def box(lo, hi, bottom: bool = True) -> Mesh:
    """Axis-aligned box from corner ``lo [3]`` to ``hi [3]`` (12 triangles; 10 without the ``bottom`` face)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    c = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], float)
    v = lo + c * (hi - lo)
    # faces as quads (corner indices), split in two triangles each
    quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    if not bottom:
        quads = quads[1:]
    t = []
    for a, b, cc, d in quads:
        t += [(a, b, cc), (a, cc, d)]
    return Mesh(v, np.array(t, np.int64))


def quad(p0, p1, p2, p3) -> Mesh:
    """Planar quad through corners ``p0..p3`` (in order), two triangles."""
    return Mesh(np.array([p0, p1, p2, p3], float), np.array([(0, 1, 2), (0, 2, 3)], np.int64))


def cylinder(radius_x: float, radius_y: float, z0: float, z1: float, segments: int = 12) -> Mesh:
    """Closed elliptic cylinder along z from ``z0`` to ``z1`` (metres)."""
    a = np.arange(segments) * 2 * np.pi / segments
    ring = np.stack([radius_x * np.cos(a), radius_y * np.sin(a)], -1)
    bottom = np.concatenate([ring, np.full((segments, 1), z0)], 1)
    top = np.concatenate([ring, np.full((segments, 1), z1)], 1)
    v = np.concatenate([bottom, top, [[0, 0, z0], [0, 0, z1]]])
    cb, ct = 2 * segments, 2 * segments + 1
    t = []
    for i in range(segments):
        j = (i + 1) % segments
        t += [(i, j, segments + j), (i, segments + j, segments + i), (cb, j, i), (ct, segments + i, segments + j)]
    return Mesh(v, np.array(t, np.int64))


def ellipsoid(rx: float, ry: float, rz: float, segments: int = 14, rings: int = 9) -> Mesh:
    """Closed UV ellipsoid centred at the origin (radii in metres)."""
    verts = [[0, 0, rz]]
    for i in range(1, rings):
        th = np.pi * i / rings
        for j in range(segments):
            ph = 2 * np.pi * j / segments
            verts.append([rx * np.sin(th) * np.cos(ph), ry * np.sin(th) * np.sin(ph), rz * np.cos(th)])
    verts.append([0, 0, -rz])
    last = len(verts) - 1
    t = []
    for j in range(segments):
        t.append((0, 1 + j, 1 + (j + 1) % segments))
    for i in range(rings - 2):
        r0, r1 = 1 + i * segments, 1 + (i + 1) * segments
        for j in range(segments):
            k = (j + 1) % segments
            t += [(r0 + j, r1 + j, r1 + k), (r0 + j, r1 + k, r0 + k)]
    r0 = 1 + (rings - 2) * segments
    for j in range(segments):
        t.append((last, r0 + (j + 1) % segments, r0 + j))
    return Mesh(np.array(verts, float), np.array(t, np.int64))


def triangle_areas(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """``[F]`` areas in square metres."""
    a, b, c = (vertices[triangles[:, i]] for i in range(3))
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)


def sample_surface(mesh: Mesh, spacing: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Uniform area-weighted random points on the surface, density ``1 / spacing^2`` per m^2.

    Returns:
        (points ``[N, 3]`` metres, unit normals ``[N, 3]``, source triangle ``[N]``)
    """
    areas = triangle_areas(mesh.vertices, mesh.triangles)
    n = int(round(areas.sum() / spacing**2))
    tri = rng.choice(len(areas), size=n, p=areas / areas.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    w0, w1, w2 = 1 - s, s * (1 - r2), s * r2
    a, b, c = (mesh.vertices[mesh.triangles[tri, i]] for i in range(3))
    pts = w0[:, None] * a + w1[:, None] * b + w2[:, None] * c
    nrm = np.cross(b - a, c - a)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return pts, nrm, tri


def write_point_ply(path: str | Path, points: np.ndarray, normals: np.ndarray | None = None, colors: np.ndarray | None = None) -> None:
    """Binary little-endian PLY of ``points [N, 3]`` (float32), optional ``normals [N, 3]`` and ``colors [N, 3]`` uint8."""
    n = len(points)
    props = [("x", "f4"), ("y", "f4"), ("z", "f4")]
    if normals is not None:
        props += [("nx", "f4"), ("ny", "f4"), ("nz", "f4")]
    if colors is not None:
        props += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    rec = np.zeros(n, dtype=[(k, "<" + t) for k, t in props])
    for i, k in enumerate("xyz"):
        rec[k] = points[:, i]
    if normals is not None:
        for i, k in enumerate(("nx", "ny", "nz")):
            rec[k] = normals[:, i]
    if colors is not None:
        for i, k in enumerate(("red", "green", "blue")):
            rec[k] = colors[:, i]
    names = {"f4": "float", "u1": "uchar"}
    head = "ply\nformat binary_little_endian 1.0\n" + f"element vertex {n}\n"
    head += "".join(f"property {names[t]} {k}\n" for k, t in props) + "end_header\n"
    write_bytes_atomic(path, head.encode("ascii") + rec.tobytes())


def write_mesh_ply(path: str | Path, mesh: Mesh, face_object: np.ndarray | None = None) -> None:
    """Binary PLY triangle mesh (float32 vertices), optional per-face ``object`` id (int32)."""
    V = mesh.vertices.astype("<f4")
    F = mesh.triangles
    face = np.zeros(len(F), dtype=[("n", "u1"), ("v", "<i4", (3,))] + ([("object", "<i4")] if face_object is not None else []))
    face["n"] = 3
    face["v"] = F
    if face_object is not None:
        face["object"] = face_object
    head = "ply\nformat binary_little_endian 1.0\n"
    head += f"element vertex {len(V)}\nproperty float x\nproperty float y\nproperty float z\n"
    head += f"element face {len(F)}\nproperty list uchar int vertex_indices\n"
    if face_object is not None:
        head += "property int object\n"
    head += "end_header\n"
    write_bytes_atomic(path, head.encode("ascii") + V.tobytes() + face.tobytes())
