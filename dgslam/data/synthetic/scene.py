"""The static furnished room: walls, floor, ceiling, tables, shelves, boxes, posters, chairs.

World frame: z up, the room spans ``[0, X] x [0, Y] x [0, Z]`` metres. Furniture positions are
given for the 6 x 5 x 3 m default room and scaled with the room size.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dgslam.data.synthetic.config import RoomConfig
from dgslam.data.synthetic.materials import MaterialTable
from dgslam.data.synthetic.mesh import Mesh, box, concat, cylinder, quad
from dgslam.data.synthetic.texture import PATTERN_POSTER, PATTERN_STRIPES



@dataclass
class Chair:
    """A chair whose seat centre is at ``(x, y)`` (metres) facing ``yaw`` (radians), seat at ``seat_height``."""

    x: float
    y: float
    yaw: float
    seat_height: float


@dataclass
class StaticScene:
    """The merged static mesh with one material id per triangle (``material [F]``) and object names."""

    mesh: Mesh
    material: np.ndarray  # [F] material id of every triangle
    obj: np.ndarray  # [F] object index of every triangle (into names)
    names: list[str]


def _place(m: Mesh, x: float, y: float, yaw: float) -> Mesh:
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:2, 3] = [x, y]
    return m.transformed(T)


def _table(x, y, sx, sy, h, top_mat, leg_mat):
    top = box([x - sx / 2, y - sy / 2, h - 0.04], [x + sx / 2, y + sy / 2, h])
    legs = []
    for dx in (-1, 1):
        for dy in (-1, 1):
            cx, cy = x + dx * (sx / 2 - 0.06), y + dy * (sy / 2 - 0.06)
            legs.append(box([cx - 0.025, cy - 0.025, 0], [cx + 0.025, cy + 0.025, h - 0.04], bottom=False))
    return [(top, top_mat, "table_top")] + [(l, leg_mat, "table_leg") for l in legs]


def chair_mesh(ch: Chair) -> list[Mesh]:
    """Seat, four legs and a backrest behind the seat (local -x is behind a person facing +x)."""
    h = ch.seat_height
    parts = [box([-0.22, -0.22, h - 0.04], [0.22, 0.22, h])]
    for dx in (-1, 1):
        for dy in (-1, 1):
            parts.append(box([dx * 0.19 - 0.02, dy * 0.19 - 0.02, 0], [dx * 0.19 + 0.02, dy * 0.19 + 0.02, h - 0.04], bottom=False))
    parts.append(box([-0.24, -0.22, h], [-0.2, 0.22, h + 0.45]))
    return [_place(p, ch.x, ch.y, ch.yaw) for p in parts]


def _clutter(count: int, tables: list[tuple], mats: MaterialTable, seed: int) -> list[tuple[Mesh, int, str]]:
    """``count`` papers, books and small boxes on the table tops ``(x, y, size_x, size_y, height)``.

    Drawn from their own random stream (``[seed, 13]``, so the rest of the room's colours do not change with
    ``count``); materials are hard-edged two-colour patterns, light on dark or dark on light.
    """
    cm = mats.fork(np.random.default_rng([seed, 13]))
    rng = cm.rng
    out = []
    for k in range(count):
        x0, y0, tx, ty, h = tables[k % len(tables)]
        if rng.random() < 0.6:  # a sheet of paper with dark print
            sx_, sy_, sz = rng.uniform(0.15, 0.3), rng.uniform(0.1, 0.21), rng.uniform(0.002, 0.006)
            mat = cm.add(rng.uniform(0.8, 0.95, 3), rng.uniform(0.05, 0.2, 3), contrast=0.2, freq=3.0, pattern=PATTERN_POSTER, jitter=0.0)
            name = "paper"
        else:  # a book or a small box
            sx_, sy_, sz = rng.uniform(0.08, 0.25), rng.uniform(0.06, 0.2), rng.uniform(0.02, 0.12)
            mat = cm.add(cm.random_color(0.05, 0.95), cm.random_color(0.05, 0.95), contrast=0.5, freq=2.0, pattern=PATTERN_POSTER, jitter=0.0)
            name = "desk_item"
        x = x0 + rng.uniform(-0.5, 0.5) * (tx - sx_)
        y = y0 + rng.uniform(-0.5, 0.5) * (ty - sy_)
        z0 = h + 0.0005 * (k + 1)  # stacked papers do not share a plane
        m = box([-sx_ / 2, -sy_ / 2, z0], [sx_ / 2, sy_ / 2, z0 + sz], bottom=False)
        out.append((_place(m, x, y, rng.uniform(-0.6, 0.6)), mat, name))
    return out


def build_room(cfg: RoomConfig, chairs: list[Chair], mats: MaterialTable) -> StaticScene:
    """Build the room of ``cfg`` with the given chairs; materials are added to ``mats``."""
    X, Y, Z = cfg.size
    sx, sy = X / 6.0, Y / 5.0
    items: list[tuple[Mesh, int, str]] = []

    def add(m, mat, name):
        items.append((m, mat, name))

    def floor_box(lo, hi):  # resting on the floor: the hidden bottom face is left out
        return box(lo, hi, bottom=lo[2] > 0)

    # the shell: six inward-facing planes (only the visible side exists, so the point cloud has no hidden surfaces)
    add(quad([0, 0, 0], [X, 0, 0], [X, Y, 0], [0, Y, 0]), mats.add([0.55, 0.42, 0.3], contrast=0.45, freq=1.2), "floor")
    add(quad([0, 0, Z], [0, Y, Z], [X, Y, Z], [X, 0, Z]), mats.add([0.85, 0.85, 0.8], contrast=0.25), "ceiling")
    add(quad([0, 0, 0], [0, Y, 0], [0, Y, Z], [0, 0, Z]), mats.add([0.75, 0.7, 0.6], contrast=0.35), "wall_x0")
    add(quad([X, 0, 0], [X, 0, Z], [X, Y, Z], [X, Y, 0]), mats.add([0.6, 0.7, 0.75], contrast=0.35), "wall_x1")
    add(quad([0, 0, 0], [0, 0, Z], [X, 0, Z], [X, 0, 0]), mats.add([0.7, 0.75, 0.62], contrast=0.35), "wall_y0")
    add(quad([0, Y, 0], [X, Y, 0], [X, Y, Z], [0, Y, Z]), mats.add([0.78, 0.68, 0.66], contrast=0.35), "wall_y1")

    if cfg.furniture:
        wood = mats.add([0.6, 0.42, 0.25], [0.45, 0.3, 0.18], contrast=0.3, pattern=PATTERN_STRIPES)
        metal = mats.add([0.3, 0.3, 0.33], contrast=0.3, freq=1.5)
        for t in _table(1.4 * sx, 3.9 * sy, 1.4, 0.8, 0.75, wood, metal):
            add(*t)
        white = mats.add([0.8, 0.78, 0.74], [0.55, 0.6, 0.7], contrast=0.3)
        for t in _table(4.9 * sx, 4.1 * sy, 1.2, 0.7, 0.72, white, metal):
            add(*t)
        # things on the tables
        add(box([1.0 * sx, 3.75 * sy, 0.75], [1.45 * sx, 4.1 * sy, 0.95]), mats.add(mats.random_color(), contrast=0.5), "box_on_table")
        add(box([1.6 * sx, 4.0 * sy, 0.75], [2.0 * sx, 4.1 * sy, 1.05]), mats.add([0.12, 0.12, 0.14], [0.3, 0.35, 0.5], contrast=0.6), "monitor")
        cup = cylinder(0.045, 0.045, 0.72, 0.84, 10).transformed(np.array([[1, 0, 0, 4.6 * sx], [0, 1, 0, 4.0 * sy], [0, 0, 1, 0], [0, 0, 0, 1.0]]))
        add(cup, mats.add([0.8, 0.2, 0.15], contrast=0.4), "cup")
        add(box([5.0 * sx, 3.9 * sy, 0.72], [5.35 * sx, 4.3 * sy, 0.82]), mats.add(mats.random_color(), contrast=0.5, pattern=PATTERN_POSTER), "books")
        # shelf against the back wall with books
        shelf = mats.add([0.5, 0.35, 0.22], [0.35, 0.25, 0.15], contrast=0.3, pattern=PATTERN_STRIPES)
        x0, x1, d, h = 2.3 * sx, 3.9 * sx, 0.4, 1.9
        y1 = Y
        add(floor_box([x0, y1 - d, 0], [x0 + 0.03, y1, h]), shelf, "shelf_side")
        add(floor_box([x1 - 0.03, y1 - d, 0], [x1, y1, h]), shelf, "shelf_side")
        add(floor_box([x0, y1 - 0.02, 0], [x1, y1, h]), shelf, "shelf_back")
        for k, z in enumerate(np.linspace(0.05, h - 0.03, 5)):
            add(box([x0, y1 - d, z], [x1, y1, z + 0.03]), shelf, "shelf_board")
            if k < 4:
                xb = x0 + 0.05
                while xb < x1 - 0.15:
                    w = mats.rng.uniform(0.03, 0.09)
                    hb = mats.rng.uniform(0.2, 0.3)
                    add(box([xb, y1 - d + 0.05, z + 0.03], [xb + w, y1 - 0.04, z + 0.03 + hb]), mats.add(mats.random_color(0.1, 0.85), contrast=0.5, freq=2.0), "book")
                    xb += w + mats.rng.uniform(0.0, 0.02)
        # a second, lower shelf on the left wall
        lx0, ly0, ly1, lh = 0.0, 1.6 * sy, 2.8 * sy, 1.1
        add(floor_box([lx0, ly0, 0], [lx0 + 0.45, ly1, lh]), mats.add([0.3, 0.45, 0.6], contrast=0.35), "cabinet")
        add(box([0.05, 1.8 * sy, lh], [0.35, 2.2 * sy, lh + 0.35]), mats.add([0.2, 0.6, 0.3], contrast=0.5), "plant_pot")
        # boxes on the floor
        for (bx, by, bw, bd, bh) in [(5.2, 0.3, 0.5, 0.5, 0.5), (5.25, 0.35, 0.4, 0.4, 0.85), (0.3, 4.2, 0.6, 0.5, 0.45), (5.5, 2.4, 0.4, 0.6, 0.35)]:
            x, y = bx * sx, by * sy
            add(floor_box([x, y, 0], [x + bw, y + bd, bh]), mats.add([0.65, 0.5, 0.32], contrast=0.45, freq=1.3), "floor_box")
        # posters and a door
        for (wall, a0, a1, z0, z1) in [("y1", 0.6, 1.9, 1.2, 2.1), ("y1", 4.3, 5.5, 1.4, 2.3), ("x0", 3.2, 4.4, 1.2, 2.0), ("x1", 0.8, 2.0, 1.3, 2.2), ("y0", 1.0, 2.0, 1.2, 2.0)]:
            mat = mats.add(mats.random_color(0.05, 0.95), mats.random_color(0.05, 0.95), contrast=0.4, freq=1.6, pattern=PATTERN_POSTER, jitter=0.0)
            if wall == "y1":
                m = box([a0 * sx, Y - 0.01, z0], [a1 * sx, Y, z1])
            elif wall == "y0":
                m = box([a0 * sx, 0, z0], [a1 * sx, 0.01, z1])
            elif wall == "x0":
                m = box([0, a0 * sy, z0], [0.01, a1 * sy, z1])
            else:
                m = box([X - 0.01, a0 * sy, z0], [X, a1 * sy, z1])
            add(m, mat, "poster")
        add(floor_box([X - 0.02, 3.2 * sy, 0], [X, 4.1 * sy, 2.05]), mats.add([0.55, 0.35, 0.2], contrast=0.3, pattern=PATTERN_STRIPES), "door")
        add(box([0.02 * sx + 1.8, Y - 0.08, 0.15], [0.02 * sx + 1.8 + 0.35, Y - 0.02, 0.75]), mats.add([0.85, 0.85, 0.85], contrast=0.2), "radiator")

    chair_mat = mats.add([0.2, 0.25, 0.5], contrast=0.4)
    for ch in chairs:
        for p in chair_mesh(ch):
            add(p, chair_mat, "chair")

    if cfg.furniture and cfg.clutter > 0:
        for m, mat, name in _clutter(cfg.clutter, [(1.4 * sx, 3.9 * sy, 1.4, 0.8, 0.75), (4.9 * sx, 4.1 * sy, 1.2, 0.7, 0.72)], mats, cfg.scene_seed):
            add(m, mat, name)
    mesh, part = concat([m for m, _, _ in items])
    material = np.array([mat for _, mat, _ in items], np.int64)[part]
    names = [n for _, _, n in items]
    return StaticScene(mesh=mesh, material=material, obj=part, names=names)
