"""Colour frame timing of the realistic sensor: a rolling shutter, motion blur from sub-frame renders.

Times (seconds after the first frame):
    row ``r`` of the frame at ``t`` is exposed over ``[t_r - E/2, t_r + E/2]`` with
    ``t_r = t + readout * (r / (H - 1) - 1/2)``: the colour timestamp ``t`` (and its ground-truth pose) is
    the mid-exposure instant of the middle row.
    Sub-frame ``j`` of ``S`` samples every row at ``t_r + E * ((j + 1/2) / S - 1/2)`` (midpoints of ``S``
    equal slices of the exposure); their average in linear light is the blurred frame.

``S`` is chosen per frame from the image motion over the exposure (camera and objects, in pixels) so that
consecutive sub-frames differ by at most ``blur_step_px`` (for an object: at 90 % of its vertices). Under a rolling shutter every row has its own
camera pose (exact); the moving objects are taken at one instant per *band* of rows, with as many bands as
make the objects move at most ``blur_step_px`` between neighbouring bands.

Static surfaces of the sub-frames are coloured by reprojection into one static-only render at the frame's
time (:class:`ReprojectionCache`, bilinear, only where that render sees the same surface); everything
else (moving objects, surfaces the reference does not see) is shaded directly. Shading is view independent,
so this changes nothing but the sampling.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from dgslam.data.synthetic.render import Band, DynamicGeometry, DynamicScenes, Renderer, RenderOutput, camera_rays, project
from dgslam.geometry.camera import Intrinsics


OBJECT_MOTION_QUANTILE = 0.9  # an object's image motion is the 90th percentile over its vertices (limb tips may step a little more)


def row_offsets(height: int, readout: float) -> np.ndarray:
    """``[H]`` seconds: each row's exposure centre relative to the frame timestamp (middle row = 0)."""
    if height < 2 or readout == 0:
        return np.zeros(height)
    return readout * (np.arange(height) / (height - 1) - 0.5)


def subframe_offsets(count: int, exposure: float) -> np.ndarray:
    """``[S]`` seconds: the sub-frame instants relative to a row's exposure centre (midpoints of ``S`` slices)."""
    return exposure * ((np.arange(count) + 0.5) / count - 0.5)


def image_motion(
    pa: np.ndarray, Ta: np.ndarray, pb: np.ndarray, Tb: np.ndarray, intr: Intrinsics, margin: float = 0.25, quantile: float = 1.0
) -> float:
    """Pixel displacement between points ``pa [N, 3]`` seen from ``Ta`` and the same points at ``pb`` from ``Tb``:
    the largest (``quantile`` 1) or the given quantile over the points.

    Only points in front of both cameras and inside the image grown by ``margin`` of its size count; 0 if none.
    """
    if len(pa) == 0:
        return 0.0
    ua, za = project(pa, Ta, intr)
    ub, zb = project(pb, Tb, intr)
    mw, mh = margin * intr.width, margin * intr.height

    def inside(u, z):
        return (z > 0.05) & (u[:, 0] > -mw) & (u[:, 0] < intr.width + mw) & (u[:, 1] > -mh) & (u[:, 1] < intr.height + mh)

    ok = inside(ua, za) & inside(ub, zb)
    if not ok.any():
        return 0.0
    d = np.linalg.norm(ua[ok] - ub[ok], axis=1)
    return float(d.max() if quantile >= 1 else np.quantile(d, quantile))


def steps_for(motion_px: float, step_px: float, cap: int) -> int:
    """Samples so that ``motion_px`` is cut into pieces of at most ``step_px``: ``ceil(motion / step)`` in ``[1, cap]``."""
    if step_px <= 0 or motion_px <= 0:
        return 1
    return int(min(max(math.ceil(motion_px / step_px - 1e-9), 1), cap))


def rolling_rays(T_rows: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """World rays ``[H, W, 6]`` of a rolling-shutter view: row ``v`` seen from ``T_rows[v] [4, 4]``; ``dirs [H, W, 3]`` camera frame."""
    H, W = dirs.shape[:2]
    rays = np.empty((H, W, 6), np.float32)
    rays[..., :3] = T_rows[:, None, :3, 3]
    rays[..., 3:] = np.einsum("hij,hwj->hwi", T_rows[:, :3, :3].astype(np.float32), dirs)
    return rays


class ReprojectionCache:
    """Colours of static world points taken from one static-only render (``ref``, seen from ``T_wc``).

    A point is served where its projection has four neighbouring reference pixels on the same surface:
    their bilinearly interpolated inverse depth agrees with the point's within ``tol`` (relative), and
    the four do not straddle a depth edge (inverse-depth spread under ``edge`` relative).
    """

    def __init__(self, ref: RenderOutput, T_wc: np.ndarray, intr: Intrinsics, tol: float = 0.004, edge: float = 0.08):
        self.rgb = ref.rgb.reshape(-1, 3)
        self.inv = np.where(ref.depth > 0, 1.0 / np.maximum(ref.depth, 1e-9), 0.0).astype(np.float32).reshape(-1)
        self.R = T_wc[:3, :3].astype(np.float32)
        self.t = T_wc[:3, 3].astype(np.float32)
        self.intr, self.tol, self.edge = intr, tol, edge

    def __call__(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        W, H = self.intr.width, self.intr.height
        pc = (points.astype(np.float32) - self.t) @ self.R
        z = pc[:, 2]
        ok = z > 0.05
        zs = np.where(ok, z, np.float32(1))
        u = self.intr.fx * pc[:, 0] / zs + self.intr.cx
        v = self.intr.fy * pc[:, 1] / zs + self.intr.cy
        u0, v0 = np.floor(u), np.floor(v)
        ok &= (u0 >= 0) & (u0 < W - 1) & (v0 >= 0) & (v0 < H - 1)
        col = np.zeros((len(points), 3), np.float32)
        idx = np.flatnonzero(ok)
        if not len(idx):
            return col, ok
        fu, fv = u[idx] - u0[idx], v[idx] - v0[idx]
        b00 = v0[idx].astype(np.int64) * W + u0[idx].astype(np.int64)
        nbs = (b00, b00 + 1, b00 + W, b00 + W + 1)
        ws = ((1 - fu) * (1 - fv), fu * (1 - fv), (1 - fu) * fv, fu * fv)
        invs = [self.inv[b] for b in nbs]
        iz = 1.0 / z[idx]
        inv_i = ws[0] * invs[0] + ws[1] * invs[1] + ws[2] * invs[2] + ws[3] * invs[3]
        lo = np.minimum(np.minimum(invs[0], invs[1]), np.minimum(invs[2], invs[3]))
        hi = np.maximum(np.maximum(invs[0], invs[1]), np.maximum(invs[2], invs[3]))
        good = (lo > 0) & (np.abs(inv_i - iz) <= self.tol * iz) & (hi - lo <= self.edge * iz)
        g = np.flatnonzero(good)
        sel = idx[g]
        acc = ws[0][g, None] * self.rgb[nbs[0][g]]
        for k in range(1, 4):
            acc += ws[k][g, None] * self.rgb[nbs[k][g]]
        col[sel] = acc
        ok[:] = False
        ok[sel] = True
        return col, ok


@dataclass
class ColourExposure:
    """One colour frame through the rolling shutter and the exposure.

    Attributes:
        linear: ``[H, W, 3]`` float32 irradiance averaged over the exposure (the render's colours to the power ``gamma``).
        kind: ``[H, W]`` int8 KIND_* seen at every row's mid-exposure instant (the dynamic mask's instant).
        instance: ``[H, W]`` int32 actor index at that instant.
        subframes: sub-frames averaged.
        bands: distinct object instants rendered for the frame (1 when nothing moves).
    """

    linear: np.ndarray
    kind: np.ndarray
    instance: np.ndarray
    subframes: int
    bands: int


def expose_colour(
    renderer: Renderer,
    path: Callable[[np.ndarray], np.ndarray],
    geometry_at: Callable[[float], DynamicGeometry | None],
    intr: Intrinsics,
    t: float,
    exposure: float,
    readout: float,
    gamma: float,
    step_px: float,
    max_subframes: int,
) -> ColourExposure:
    """Render the colour frame at time ``t`` (seconds after the first frame) with blur and rolling shutter.

    ``path(times [N]) -> [N, 4, 4]`` camera-to-world poses; ``geometry_at(time)`` the moving parts at a time
    (None or empty when nothing moves); exposure and readout in seconds.

    The static scene's image motion over the exposure sets the sub-frame count of the whole view; an object
    that moves faster in the image gets more sub-frames in a window around it. The objects are taken at
    instants quantised to the time they need to move ``step_px`` in the image, so rows whose times fall in
    one quantum share one geometry (the bands).
    """
    H, W = intr.height, intr.width
    dirs = renderer.directions(intr)
    T_mid = path(np.array([t]))[0]
    # the static scene's motion over the exposure: a grid of pixels, whose depth is cast from their rays alone
    gy, gx = np.mgrid[0 : H : max(H // 12, 1), 0 : W : max(W // 16, 1)]
    grid_rays = np.ascontiguousarray(camera_rays(T_mid, intr, dirs)[gy, gx])
    z = renderer.render_rays(grid_rays, intr, [], shade=False).depth
    keep = z > 0
    pc = np.stack([(gx[keep] - intr.cx) / intr.fx * z[keep], (gy[keep] - intr.cy) / intr.fy * z[keep], z[keep]], 1)
    pw = pc @ T_mid[:3, :3].T + T_mid[:3, 3]
    Ta, Tb = path(np.array([t - exposure / 2, t + exposure / 2]))
    S_cam = steps_for(image_motion(pw, Ta, pw, Tb, intr), step_px, max_subframes) if exposure > 0 else 1
    # every object's motion: over the exposure (its sub-frames), and its image speed (the time quantum)
    windows: list[tuple[int, tuple[int, int, int, int]]] = []
    quantum = math.inf
    span = exposure if exposure > 0 else readout
    ga, gb = (geometry_at(t - span / 2), geometry_at(t + span / 2)) if span > 0 else (geometry_at(t),) * 2
    if ga is not None and gb is not None and len(ga.mesh.vertices) and len(ga.mesh.vertices) == len(gb.mesh.vertices):
        owner = np.zeros(len(ga.mesh.vertices), np.int64)
        owner[ga.mesh.triangles.reshape(-1)] = np.repeat(ga.instance, 3)
        Pa, Pb = (Ta, Tb) if exposure > 0 else (T_mid, T_mid)
        fastest = 0.0
        for k in np.unique(owner):
            va, vb = ga.mesh.vertices[owner == k], gb.mesh.vertices[owner == k]
            m = image_motion(va, Pa, vb, Pb, intr, quantile=OBJECT_MOTION_QUANTILE)
            fastest = max(fastest, m)
            S_k = steps_for(m, step_px, max_subframes) if exposure > 0 else 1
            if S_k > S_cam:
                win = object_window(va, vb, path, t, exposure, readout, intr, margin=int(math.ceil(2 * step_px)) + 2)
                if win is not None:
                    windows.append((S_k, win))
        if fastest > 0 and step_px > 0:
            quantum = span * step_px / fastest
    rows = row_offsets(H, readout)
    cache = None
    if S_cam > 1 or windows:  # more than one view of the static scene: colour it from one shaded reference
        ref = renderer.render(T_mid, intr, None)
        cache = ReprojectionCache(ref, T_mid, intr)
    has_objects = ga is not None and len(ga.mesh.triangles) > 0
    all_window = None
    if has_objects:
        all_window = object_window(ga.mesh.vertices, gb.mesh.vertices, path, t, exposure, readout, intr, margin=int(math.ceil(2 * step_px)) + 2)
    views = [(S_cam, (0, W, 0, H))] + sorted(windows)  # the most sub-frames last, where windows overlap

    def quanta(e: float, v0: int, v1: int) -> np.ndarray:
        off = e + rows[v0:v1]
        return np.round(off / quantum).astype(np.int64) if math.isfinite(quantum) else np.zeros(v1 - v0, np.int64)

    scenes, index = None, {}
    if has_objects and all_window is not None:
        qs = sorted({int(q) for S, (_, _, v0, v1) in views for e in subframe_offsets(S, exposure) for q in np.unique(quanta(float(e), v0, v1))} | {0})
        index = {q: k for k, q in enumerate(qs)}
        step = quantum if math.isfinite(quantum) else 0.0
        scenes = DynamicScenes([geometry_at(t + q * step) for q in qs])

    def view(e: float, shade: bool, win=(0, W, 0, H)) -> RenderOutput:
        u0, u1, v0, v1 = win
        T_rows = path(t + e + rows[v0:v1]) if readout > 0 else np.repeat(path(np.array([t + e])), v1 - v0, 0)
        bands = []
        if scenes is not None:
            q = quanta(e, v0, v1)
            cuts = np.concatenate([[0], np.flatnonzero(np.diff(q)) + 1, [v1 - v0]])
            bands = [Band(v0 + a, v0 + b, None, T_rows[[a, b - 1]], key=index[int(q[a])]) for a, b in zip(cuts[:-1], cuts[1:])]
        rays = rolling_rays(T_rows, np.ascontiguousarray(dirs[v0:v1, u0:u1]))
        cols = None if all_window is None else all_window[:2]
        return renderer.render_rays(rays, intr, bands, shade, cache if shade else None, origin=(u0, v0), scenes=scenes, columns=cols)

    def average(S: int, win=(0, W, 0, H)):
        acc, mid = None, None
        for j, e in enumerate(subframe_offsets(S, exposure)):
            r = view(float(e), True, win)
            lin = np.power(r.rgb, gamma, dtype=np.float64) if gamma != 1 else r.rgb.astype(np.float64)
            acc = lin if acc is None else acc + lin
            if S % 2 == 1 and j == S // 2:
                mid = r
        return acc / S, mid

    linear, mid = average(S_cam)
    for S_k, (u0, u1, v0, v1) in views[1:]:
        linear[v0:v1, u0:u1] = average(S_k, (u0, u1, v0, v1))[0]
    if mid is None:  # an even count has no sub-frame at mid-exposure: label pixels at that instant apart
        mid = view(0.0, False)
    n_inst = scenes.count if scenes is not None else 1
    return ColourExposure(linear.astype(np.float32), mid.kind, mid.instance, max(S for S, _ in views), n_inst)


def object_window(va, vb, path, t: float, exposure: float, readout: float, intr: Intrinsics, margin: int):
    """Pixel window ``(u0, u1, v0, v1)`` holding the objects' vertices (``va`` at exposure start, ``vb`` at its end)
    as seen from the camera over the whole frame (first row's exposure start to the last row's end); None if off screen."""
    span = (exposure + readout) / 2
    boxes = []
    for T in path(np.array([t - span, t, t + span])):
        for v in (va, vb):
            uv, z = project(v, T, intr)
            if (z <= 0.05).any():
                return (0, intr.width, 0, intr.height)
            boxes.append((uv[:, 0].min(), uv[:, 0].max(), uv[:, 1].min(), uv[:, 1].max()))
    u0 = max(int(math.floor(min(b[0] for b in boxes))) - margin, 0)
    u1 = min(int(math.ceil(max(b[1] for b in boxes))) + margin + 1, intr.width)
    v0 = max(int(math.floor(min(b[2] for b in boxes))) - margin, 0)
    v1 = min(int(math.ceil(max(b[3] for b in boxes))) + margin + 1, intr.height)
    if u0 >= u1 or v0 >= v1:
        return None
    return (u0, u1, v0, v1)
