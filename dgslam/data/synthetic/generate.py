"""Build the world of a preset and write a sequence in the TUM layout (plus masks, static cloud, mesh, manifest).

Output folder::

    rgb.txt depth.txt groundtruth.txt      TUM lists; groundtruth = camera-to-world "t tx ty tz qx qy qz qw" at the colour timestamps
    rgb/<t>.png depth/<td>.png             8-bit RGB, 16-bit depth (depth_scale units per metre, 0 = invalid); under the
                                           realistic sensor the depth frames have their own times td (associate them, data.max_dt)
    dynamic_mask/<t>.png                   255 where the pixel sees a moving object (person, balloon, box), at the colour frame's instant
    semantic_mask/<t>.png                  255 where the person prior says "person" (balloons and boxes never)
    static_points.ply static_mesh.ply      static scene only, metres, world frame of groundtruth.txt
    manifest.json                          preset, seed, intrinsics, generator version, sensor profile and values, per-frame coverage

Sensor profiles (``sensor.profile``): ``ideal`` is generator 1.2's sensor (global-shutter snapshots, colour, depth
and ground truth at the same instants, constant colour noise), byte for byte; ``realistic`` (the default) is a
hand-held Kinect v1: rolling shutter and motion blur (``shutter.py``), auto-exposure, vignetting, lens blur,
shot/read noise, Bayer mosaic, response curve (``exposure.py``), a disparity depth sensor with flying pixels and
holes (``depth_kinect.py``), and depth frames at their own offset, jittered times. The colour timestamp is the
mid-exposure instant of the middle row; the dynamic mask is what each row sees at its mid-exposure instant.

Random streams are keyed by (seed, purpose[, frame]) so each frame can be rendered on its own
and the same preset + seed give byte-identical files.
"""
from __future__ import annotations

import os
import shutil
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path

import cv2
import numpy as np
import torch
from tqdm import tqdm

from dgslam.config import ConfigError, to_dict
from dgslam.data.synthetic.actors import KIND_BALLOON, KIND_BOX, KIND_NAMES, KIND_PERSON, Balloon, MovingBox, Person
from dgslam.data.synthetic.config import SyntheticPreset
from dgslam.data.synthetic.depth_kinect import measure_depth_realistic
from dgslam.data.synthetic.exposure import auto_exposure, measure_color_realistic
from dgslam.data.synthetic.materials import MaterialTable
from dgslam.data.synthetic.mesh import sample_surface, write_mesh_ply, write_point_ply
from dgslam.data.synthetic.preset import intrinsics_of, sensor_values_used
from dgslam.data.synthetic.render import DynamicGeometry, Renderer, RenderOutput, merge_parts
from dgslam.data.synthetic.scene import StaticScene, build_room
from dgslam.data.synthetic.sensor import measure_color, measure_depth, semantic_prior
from dgslam.data.synthetic.texture import SolidTexture
from dgslam.data.synthetic.shutter import expose_colour
from dgslam.data.synthetic.trajectory import CameraPath
from dgslam.geometry.camera import Intrinsics
from dgslam.geometry.se3 import rotmat_to_quat
from dgslam.utils.io import write_bytes_atomic, write_json_atomic, write_text_atomic

GENERATOR_VERSION = "1.3"  # bump whenever the files written for a given preset + seed change (it keys the cache)

# purposes of the random streams
_RNG_CAMERA, _RNG_ACTORS, _RNG_POINTS, _RNG_SENSOR, _RNG_EXPOSURE, _RNG_DEPTH_TIME = 1, 2, 3, 4, 5, 6
METERING_SIZE = (64, 48)  # pixels of the small render each frame's auto-exposure meters


@dataclass
class World:
    """Everything needed to render any frame of a preset."""

    cfg: SyntheticPreset
    intr: Intrinsics
    times: np.ndarray  # [N] seconds, colour timestamps (and ground truth)
    poses: np.ndarray  # [N, 4, 4] camera-to-world at the colour timestamps
    static: StaticScene
    renderer: Renderer
    actors: list  # [(kind, actor)]
    path: CameraPath | None = None  # the camera at any time (seconds after times[0])
    depth_times: np.ndarray | None = None  # [N] seconds, depth frame timestamps (= times under the ideal profile)
    gains: np.ndarray | None = None  # [N] auto-exposure gain per colour frame (realistic)
    ir_reflectance: np.ndarray | None = None  # [M] infrared reflectance per material id (realistic depth holes)
    glossy: np.ndarray | None = None  # [M] bool, glossy materials (realistic depth holes)

    def pose_at(self, t: np.ndarray) -> np.ndarray:
        """Camera-to-world poses ``[N, 4, 4]`` at absolute timestamps ``t [N]`` seconds."""
        return self.path(np.atleast_1d(np.asarray(t, float)) - self.times[0])


def dynamic_geometry(world: World, t: float) -> DynamicGeometry | None:
    """The moving parts at ``t`` seconds after the first frame, merged (None when the preset has none)."""
    if not world.actors:
        return None
    return merge_parts([(kind, k + 1, a.parts(t)) for k, (kind, a) in enumerate(world.actors)])


def build_world(cfg: SyntheticPreset) -> World:
    n = cfg.num_frames
    times = cfg.sensor.t0 + np.arange(n) / cfg.sensor.fps
    duration = float(times[-1] - times[0])
    # the room's colours come from their own random stream, so the room looks the same in every preset
    mats = MaterialTable(np.random.default_rng([cfg.room.scene_seed, 11]))
    actor_mats = mats.fork(np.random.default_rng([cfg.room.scene_seed, 12]))
    actor_rng = np.random.default_rng([cfg.seed, _RNG_ACTORS])
    people = [Person(p, actor_mats, duration, actor_rng) for p in cfg.people]
    actors = [(KIND_PERSON, p) for p in people]
    actors += [(KIND_BALLOON, Balloon(b, actor_mats, duration, actor_rng)) for b in cfg.balloons]
    actors += [(KIND_BOX, MovingBox(b, actor_mats, duration, actor_rng)) for b in cfg.boxes]
    chairs = [c for c in (p.chair() for p in people) if c is not None]
    static = build_room(cfg.room, chairs, mats)
    texture = SolidTexture(cfg.room.scene_seed, cfg.room.texture_scale)
    X, Y, Z = cfg.room.size
    materials = mats.arrays()
    if cfg.room.texture_contrast != 1.0:  # plainer room surfaces (the actors keep theirs)
        ids = np.unique(static.material)
        k = np.float32(cfg.room.texture_contrast)
        materials.contrast[ids] *= k
        materials.second[ids] = materials.base[ids] + (materials.second[ids] - materials.base[ids]) * k
    renderer = Renderer(static, materials, texture, light=np.array([X / 2, Y / 2, Z - 0.05]))
    path = CameraPath(cfg.camera, duration, np.random.default_rng([cfg.seed, _RNG_CAMERA]))
    poses = path(times - times[0])
    world = World(cfg, intrinsics_of(cfg), times, poses, static, renderer, actors, path, depth_times=times)
    if cfg.sensor.profile == "realistic":
        _realistic_sensor_state(world)
    return world


def _realistic_sensor_state(world: World) -> None:
    """Depth timestamps, auto-exposure gains and the materials' infrared properties of a realistic sensor."""
    cfg, s = world.cfg, world.cfg.sensor
    n = len(world.times)
    rng = np.random.default_rng([cfg.seed, _RNG_DEPTH_TIME])
    jitter = np.clip(rng.standard_normal(n), -3, 3) * s.depth_jitter_ms
    world.depth_times = world.times + (s.depth_offset_ms + jitter) / 1000.0
    mats = world.renderer.materials
    lum = np.array([0.2126, 0.7152, 0.0722], np.float32)
    world.ir_reflectance = 0.5 * (mats.base @ lum + mats.second @ lum)
    names = np.array(world.static.names)
    unknown = sorted(set(s.glossy_objects) - set(names.tolist()))
    if unknown:
        raise ConfigError(f"preset {cfg.name!r}: key 'sensor.glossy_objects' names {unknown}: not objects of the room (known: {', '.join(sorted(set(names.tolist())))})")
    glossy_tri = np.isin(names[world.static.obj], list(s.glossy_objects))
    world.glossy = np.zeros(len(mats.base), bool)
    world.glossy[np.unique(world.static.material[glossy_tri])] = True
    small = world.intr.scaled(*METERING_SIZE)
    metering = []
    for i in range(n):
        r = world.renderer.render(world.poses[i], small, dynamic_geometry(world, float(world.times[i] - world.times[0])))
        metering.append(np.power(r.rgb, s.gamma))
    world.gains = auto_exposure(metering, s, np.random.default_rng([cfg.seed, _RNG_EXPOSURE]))


def render_view(world: World, i: int, dynamic: bool = True, T_wc: np.ndarray | None = None) -> RenderOutput:
    """Noise-free render of frame ``i`` (its time and pose, or ``T_wc``), with or without the moving objects."""
    t = float(world.times[i] - world.times[0])
    geo = None
    if dynamic and world.actors:
        geo = merge_parts([(kind, k + 1, a.parts(t)) for k, (kind, a) in enumerate(world.actors)])
    return world.renderer.render(world.poses[i] if T_wc is None else T_wc, world.intr, geo)


@dataclass
class FrameImages:
    rgb: np.ndarray  # [H, W, 3] uint8
    depth: np.ndarray  # [H, W] uint16
    dynamic: np.ndarray  # [H, W] uint8, 255 = moving object
    semantic: np.ndarray  # [H, W] uint8, 255 = person prior
    kind: np.ndarray  # [H, W] int8 KIND_* (noise free)
    subframes: int = 1  # sub-frames averaged into the colour image (realistic motion blur)


def depth_view(world: World, i: int) -> RenderOutput:
    """Noise-free render of depth frame ``i``: its own time and pose, the moving objects at that time, no shading."""
    td = float(world.depth_times[i] - world.times[0])
    return world.renderer.render(world.path(np.array([td]))[0], world.intr, dynamic_geometry(world, td), shade=False)


def frame_images(world: World, i: int) -> FrameImages:
    """Render frame ``i`` through the sensor model of ``world.cfg.sensor.profile``."""
    cfg = world.cfg
    if cfg.sensor.profile == "realistic":
        return _frame_images_realistic(world, i)
    r = render_view(world, i)
    rng = np.random.default_rng([cfg.seed, _RNG_SENSOR, i])
    depth = measure_depth(r.depth, cfg.sensor, rng)
    rgb = measure_color(r.rgb, cfg.sensor, rng)
    dyn = ((r.kind > 0) * 255).astype(np.uint8)
    sem = semantic_prior(r.kind == KIND_PERSON, cfg.prior, rng)
    return FrameImages(rgb, depth, dyn, sem, r.kind)


def _frame_images_realistic(world: World, i: int) -> FrameImages:
    cfg, s = world.cfg, world.cfg.sensor
    t = float(world.times[i] - world.times[0])
    col = expose_colour(
        world.renderer, world.path.batch, lambda tt: dynamic_geometry(world, tt), world.intr, t,
        s.exposure_ms / 1000.0, s.readout_ms / 1000.0, s.gamma, s.blur_step_px, s.max_subframes,
    )  # fmt: skip
    rng = np.random.default_rng([cfg.seed, _RNG_SENSOR, i])
    rgb = measure_color_realistic(col.linear, float(world.gains[i]), s, rng)
    depth = measure_depth_realistic(depth_view(world, i), s, rng, world.ir_reflectance, world.glossy, world.intr.fx)
    dyn = ((col.kind > 0) * 255).astype(np.uint8)
    sem = semantic_prior(col.kind == KIND_PERSON, cfg.prior, rng)
    return FrameImages(rgb, depth, dyn, sem, col.kind, col.subframes)


def _png(path: Path, img: np.ndarray) -> None:
    if img.ndim == 3:
        img = img[..., ::-1]  # RGB -> BGR for OpenCV
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(img), [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise IOError(f"could not encode {path}")
    write_bytes_atomic(path, buf.tobytes())


def write_static_geometry(world: World, out: Path) -> int:
    """Write ``static_points.ply`` (with normals and albedo colours) and ``static_mesh.ply``; -> point count."""
    cfg = world.cfg
    st = world.static
    rng = np.random.default_rng([cfg.seed, _RNG_POINTS])
    pts, nrm, tri = sample_surface(st.mesh, cfg.static_points_spacing, rng)
    col = np.zeros((len(pts), 3), np.uint8)
    step = 500_000
    for a in range(0, len(pts), step):
        b = min(a + step, len(pts))
        alb = world.renderer.texture.albedo(pts[a:b].astype(np.float32), st.material[tri[a:b]], world.renderer.materials)
        col[a:b] = np.round(alb * 255).astype(np.uint8)
    write_point_ply(out / "static_points.ply", pts, nrm, col)
    write_mesh_ply(out / "static_mesh.ply", st.mesh, st.obj)
    return len(pts)


def _ts(t: float) -> str:
    return f"{t:.6f}"


def _frame_stats(f: FrameImages) -> dict:
    """What the manifest keeps of one frame: sub-frames and coverages."""
    st = {name: round(float((f.kind == k).mean()), 5) for k, name in KIND_NAMES.items() if k > 0}
    st["dynamic"] = round(float((f.dynamic > 0).mean()), 5)
    st["valid_depth"] = round(float((f.depth > 0).mean()), 5)
    st["subframes"] = f.subframes
    return st


def render_frames(cfg: SyntheticPreset, out: Path, indices, world: World | None = None, on_frame=None) -> dict[int, dict]:
    """Render frames ``indices`` of ``cfg`` and write their four PNGs into ``out``; -> ``{i: frame stats}``.

    Builds the world when ``world`` is None (a worker process). ``on_frame()`` is called after each frame.
    """
    world = build_world(cfg) if world is None else world
    stats = {}
    # PNG encoding and writing run in one background thread (OpenCV releases the GIL), overlapping the next render
    with ThreadPoolExecutor(1) as writer:
        pending = []
        for i in indices:
            f = frame_images(world, i)
            ts, tsd = _ts(world.times[i]), _ts(world.depth_times[i])
            for sub, img, stamp in (("rgb", f.rgb, ts), ("depth", f.depth, tsd), ("dynamic_mask", f.dynamic, ts), ("semantic_mask", f.semantic, ts)):
                pending.append(writer.submit(_png, out / sub / f"{stamp}.png", img))
            stats[i] = _frame_stats(f)
            while len(pending) > 16:  # bound the queue (memory); re-raises a writer error
                pending.pop(0).result()
            if on_frame is not None:
                on_frame()
        for fut in pending:
            fut.result()
    return stats


def default_workers() -> int:
    """Frame-rendering processes when none is asked for: 2 where the machine has 2 or more cores, else 1."""
    return 2 if (os.cpu_count() or 1) >= 2 else 1


MIN_FRAMES_PER_WORKER = 12  # shorter sequences render in one process (a worker's start-up costs a few seconds)


def write_sequence(cfg: SyntheticPreset, out: Path, progress: bool = True, timings: dict | None = None, workers: int = 0) -> dict:
    """Render ``cfg`` into the (existing, empty) folder ``out``; returns the manifest.

    ``workers`` processes render interleaved frames (0 = :func:`default_workers`); every frame draws from
    its own random streams, so the files are the same for any count. ``timings`` (optional dict) receives
    wall and CPU seconds (worker processes included) of the setup (world + static cloud and mesh) and of
    the frames (render, sensor model, PNG writing); they are never written to disk.
    """
    wall0, cpu0 = time.perf_counter(), time.process_time()
    world = build_world(cfg)
    for sub in ("rgb", "depth", "dynamic_mask", "semantic_mask"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    n_points = write_static_geometry(world, out)
    wall1, cpu1 = time.perf_counter(), time.process_time()
    children0 = os.times()
    n = cfg.num_frames
    workers = min(workers or default_workers(), max(n // MIN_FRAMES_PER_WORKER, 1))
    bar = tqdm(total=n, desc=f"synthetic {cfg.name}", unit="frame", disable=not progress)
    if workers <= 1:
        stats = render_frames(cfg, out, range(n), world, on_frame=lambda: bar.update(1))
    else:
        stats = {}
        with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
            futs = [pool.submit(render_frames, cfg, out, range(k, n, workers)) for k in range(workers)]
            while not all(f.done() for f in futs):
                time.sleep(0.5)
                bar.update(sum(1 for _ in (out / "rgb").glob("*.png")) - bar.n)
            for f in futs:
                stats.update(f.result())
        bar.update(n - bar.n)
    bar.close()
    children1 = os.times()
    rgb_lines = ["# color images", "# synthetic dgslam sequence", "# timestamp filename"]
    depth_lines = ["# depth maps", "# synthetic dgslam sequence", "# timestamp filename"]
    gt_lines = ["# ground truth trajectory (camera-to-world)", "# synthetic dgslam sequence", "# timestamp tx ty tz qx qy qz qw"]
    quats = rotmat_to_quat(torch.from_numpy(world.poses[:, :3, :3])).numpy()
    coverage = {name: [stats[i][name] for i in range(n)] for k, name in KIND_NAMES.items() if k > 0}
    coverage["dynamic"] = [stats[i]["dynamic"] for i in range(n)]
    coverage["valid_depth"] = [stats[i]["valid_depth"] for i in range(n)]
    subframes = [stats[i]["subframes"] for i in range(n)]
    for i in range(n):
        ts, tsd = _ts(world.times[i]), _ts(world.depth_times[i])
        rgb_lines.append(f"{ts} rgb/{ts}.png")
        depth_lines.append(f"{tsd} depth/{tsd}.png")
        t, q = world.poses[i, :3, 3], quats[i]
        gt_lines.append(ts + " " + " ".join(f"{x:.9f}" for x in (*t, *q)))
    if timings is not None:
        child_cpu = (children1.children_user + children1.children_system) - (children0.children_user + children0.children_system)
        timings.update(
            setup_wall=wall1 - wall0, setup_cpu=cpu1 - cpu0, frames_wall=time.perf_counter() - wall1,
            frames_cpu=time.process_time() - cpu1 + child_cpu, workers=workers,
        )  # fmt: skip
    write_text_atomic(out / "rgb.txt", "\n".join(rgb_lines) + "\n")
    write_text_atomic(out / "depth.txt", "\n".join(depth_lines) + "\n")
    write_text_atomic(out / "groundtruth.txt", "\n".join(gt_lines) + "\n")
    it = world.intr
    manifest = {
        "preset": cfg.name,
        "seed": cfg.seed,
        "generator_version": GENERATOR_VERSION,
        "num_frames": cfg.num_frames,
        "fps": cfg.sensor.fps,
        "depth_scale": cfg.sensor.depth_scale,
        "intrinsics": {"fx": it.fx, "fy": it.fy, "cx": it.cx, "cy": it.cy, "width": it.width, "height": it.height},
        "world": "z up; room spans [0, size] metres; groundtruth.txt holds camera-to-world poses (OpenCV camera axes)",
        "static_points": n_points,
        "mask_labels": {"dynamic_mask": "255 = person, balloon or box", "semantic_mask": "255 = person (prior)"},
        "coverage_mean": {k: round(float(np.mean(v)), 5) for k, v in coverage.items()},
        "coverage_max": {k: round(float(np.max(v)), 5) for k, v in coverage.items()},
        "coverage_per_frame": coverage,
        "sensor": {
            "profile": cfg.sensor.profile,
            "values_used": sensor_values_used(cfg.sensor),
            "timestamp": "colour = mid-exposure of the middle row (ground truth at it); depth = global-shutter snapshot at its own timestamp",
            "subframes_per_frame": subframes,
            "gain_per_frame": [] if world.gains is None else [round(float(g), 5) for g in world.gains],
            "depth_minus_colour_ms": [round(float(x), 3) for x in (world.depth_times - world.times) * 1000.0],
        },
        "config": to_dict(cfg),
    }
    write_json_atomic(out / "manifest.json", manifest)
    return manifest


def generate_sequence(cfg: SyntheticPreset, out_dir: str | os.PathLike, overwrite: bool = False, progress: bool = True, workers: int = 0) -> Path:
    """Render into a temporary sibling folder, then rename it to ``out_dir`` (so a crash leaves no half sequence).

    Raises:
        FileExistsError: ``out_dir`` exists and is not empty, and ``overwrite`` is false.
    """
    out = Path(out_dir).expanduser().resolve()
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise FileExistsError(f"{out} exists and is not empty (pass overwrite / --overwrite to replace it)")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.tmp-"))
    try:
        write_sequence(cfg, tmp, progress, workers=workers)
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return out
