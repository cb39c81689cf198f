"""Build the world of a preset and write a sequence in the TUM layout (plus masks, static cloud, mesh, manifest).

Output folder::

    rgb.txt depth.txt groundtruth.txt      TUM lists; groundtruth = camera-to-world "t tx ty tz qx qy qz qw"
    rgb/<t>.png depth/<t>.png              8-bit RGB, 16-bit depth (depth_scale units per metre, 0 = invalid)
    dynamic_mask/<t>.png                   255 where the pixel sees a moving object (person, balloon, box)
    semantic_mask/<t>.png                  255 where the person prior says "person" (balloons and boxes never)
    static_points.ply static_mesh.ply      static scene only, metres, world frame of groundtruth.txt
    manifest.json                          preset, seed, intrinsics, generator version, per-frame coverage

Random streams are keyed by (seed, purpose[, frame]) so each frame can be rendered on its own
and the same preset + seed give byte-identical files.
"""
from __future__ import annotations

import os
import shutil
import tempfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from dgslam.config import ConfigError, load_typed, to_dict
from dgslam.data.synthetic.actors import KIND_BALLOON, KIND_BOX, KIND_NAMES, KIND_PERSON, Balloon, MovingBox, Person
from dgslam.data.synthetic.config import SyntheticPreset
from dgslam.data.synthetic.materials import MaterialTable
from dgslam.data.synthetic.mesh import sample_surface, write_mesh_ply, write_point_ply
from dgslam.data.synthetic.render import Renderer, RenderOutput, merge_parts
from dgslam.data.synthetic.scene import StaticScene, build_room
from dgslam.data.synthetic.sensor import measure_color, measure_depth, semantic_prior
from dgslam.data.synthetic.texture import SolidTexture
from dgslam.data.synthetic.trajectory import camera_trajectory
from dgslam.geometry.camera import Intrinsics
from dgslam.geometry.se3 import rotmat_to_quat
from dgslam.utils.io import write_bytes_atomic, write_json_atomic, write_text_atomic

GENERATOR_VERSION = "1.2"  # bump whenever the files written for a given preset + seed change (it keys the cache)
PRESET_DIR = Path(__file__).resolve().parents[3] / "configs" / "synthetic"
TUM_FR3 = Intrinsics(fx=535.4, fy=539.2, cx=320.1, cy=247.6, width=640, height=480)

# purposes of the random streams
_RNG_CAMERA, _RNG_ACTORS, _RNG_POINTS, _RNG_SENSOR = 1, 2, 3, 4


def preset_path(preset: str | os.PathLike) -> Path:
    """A preset name ("walking_xyz") or a YAML path -> the YAML path.

    A relative path that does not exist from the working directory is tried from the repository
    root, so ``configs/synthetic/walking_xyz.yaml`` works from anywhere.
    """
    p = Path(preset).expanduser()
    if p.suffix in (".yaml", ".yml") or p.is_file():
        if not p.is_file() and not p.is_absolute() and (PRESET_DIR.parents[1] / p).is_file():
            return PRESET_DIR.parents[1] / p
        return p
    cand = PRESET_DIR / f"{preset}.yaml"
    if not cand.is_file():
        known = ", ".join(sorted(x.stem for x in PRESET_DIR.glob("*.yaml") if not x.stem.startswith("_")))
        raise FileNotFoundError(f"no synthetic preset named {preset!r} (looked at {cand}); known presets: {known}")
    return cand


def load_preset(preset: str | os.PathLike, overrides=()) -> SyntheticPreset:
    """Load a preset by name or path with ``key.sub=value`` overrides; ``name`` defaults to the file stem."""
    path = preset_path(preset)
    cfg = load_typed(SyntheticPreset, path, list(overrides))
    if not cfg.name:
        cfg.name = path.stem
    validate_preset(cfg, str(path))
    return cfg


def validate_preset(cfg: SyntheticPreset, source: str = "<preset>") -> None:
    """Check values the types cannot: list lengths, signs, ranges.

    Raises:
        ConfigError: naming the key, the value and ``source``.
    """

    def bad(key, value, want):
        raise ConfigError(f"{source}: key '{key}' = {value!r}: expected {want}")

    def vec3(key, v):
        if len(v) != 3:
            bad(key, v, "a list of 3 numbers")

    def positive(key, v, strict=True):
        if v < 0 or (strict and v == 0):
            bad(key, v, "a number > 0" if strict else "a number >= 0")

    positive("num_frames", cfg.num_frames)
    positive("static_points_spacing", cfg.static_points_spacing)
    s = cfg.sensor
    for k in ("width", "height", "fps", "depth_scale", "depth_max"):
        positive(f"sensor.{k}", getattr(s, k))
    for k in ("depth_min", "depth_sigma_base", "depth_sigma_quad", "edge_threshold", "edge_dropout_width", "color_noise"):
        positive(f"sensor.{k}", getattr(s, k), strict=False)
    if s.depth_min >= s.depth_max:
        bad("sensor.depth_min", s.depth_min, f"less than sensor.depth_max = {s.depth_max}")
    for k in ("edge_dropout_prob", "random_dropout_prob"):
        if not 0 <= getattr(s, k) <= 1:
            bad(f"sensor.{k}", getattr(s, k), "a probability in [0, 1]")
    if not 0 <= cfg.prior.missed_frame_prob <= 1:
        bad("prior.missed_frame_prob", cfg.prior.missed_frame_prob, "a probability in [0, 1]")
    c = cfg.camera
    for k in ("center", "look_at", "trans_amplitude", "rot_amplitude"):
        vec3(f"camera.{k}", getattr(c, k))
    for k in ("trans_speed", "rot_speed", "speed_variation"):
        positive(f"camera.{k}", getattr(c, k), strict=False)
    positive("camera.components", c.components)
    vec3("room.size", cfg.room.size)
    positive("room.texture_scale", cfg.room.texture_scale)

    def waypoints(key, wps):
        if not wps or any(len(w) != 2 for w in wps):
            bad(key, wps, "a non-empty list of [x, y] pairs (metres)")

    for i, p in enumerate(cfg.people):
        waypoints(f"people[{i}].waypoints", p.waypoints)
        positive(f"people[{i}].speed", p.speed, strict=False)
        positive(f"people[{i}].height", p.height)
        if p.sit_at >= len(p.waypoints):
            bad(f"people[{i}].sit_at", p.sit_at, f"-1 or a waypoint index < {len(p.waypoints)}")
    for i, b in enumerate(cfg.balloons):
        vec3(f"balloons[{i}].center", b.center)
        vec3(f"balloons[{i}].amplitude", b.amplitude)
        positive(f"balloons[{i}].radius", b.radius)
        positive(f"balloons[{i}].speed", b.speed, strict=False)
    for i, b in enumerate(cfg.boxes):
        waypoints(f"boxes[{i}].waypoints", b.waypoints)
        vec3(f"boxes[{i}].size", b.size)
        positive(f"boxes[{i}].speed", b.speed, strict=False)


def intrinsics_of(cfg: SyntheticPreset) -> Intrinsics:
    """TUM fr3 intrinsics scaled to the preset's resolution."""
    s = cfg.sensor
    return TUM_FR3 if (s.width, s.height) == (640, 480) else TUM_FR3.scaled(s.width, s.height)


@dataclass
class World:
    """Everything needed to render any frame of a preset."""

    cfg: SyntheticPreset
    intr: Intrinsics
    times: np.ndarray  # [N] seconds
    poses: np.ndarray  # [N, 4, 4] camera-to-world
    static: StaticScene
    renderer: Renderer
    actors: list  # [(kind, actor)]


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
    renderer = Renderer(static, mats.arrays(), texture, light=np.array([X / 2, Y / 2, Z - 0.05]))
    poses = camera_trajectory(cfg.camera, times, np.random.default_rng([cfg.seed, _RNG_CAMERA]))
    return World(cfg, intrinsics_of(cfg), times, poses, static, renderer, actors)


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


def frame_images(world: World, i: int) -> FrameImages:
    """Render frame ``i`` through the sensor model."""
    cfg = world.cfg
    r = render_view(world, i)
    rng = np.random.default_rng([cfg.seed, _RNG_SENSOR, i])
    depth = measure_depth(r.depth, cfg.sensor, rng)
    rgb = measure_color(r.rgb, cfg.sensor, rng)
    dyn = ((r.kind > 0) * 255).astype(np.uint8)
    sem = semantic_prior(r.kind == KIND_PERSON, cfg.prior, rng)
    return FrameImages(rgb, depth, dyn, sem, r.kind)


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


def write_sequence(cfg: SyntheticPreset, out: Path, progress: bool = True, timings: dict | None = None) -> dict:
    """Render ``cfg`` into the (existing, empty) folder ``out``; returns the manifest.

    ``timings`` (optional dict) receives wall and CPU seconds of the setup (world + static cloud and
    mesh) and of the frames (render, sensor model, PNG writing); they are never written to disk.
    """
    import time

    from tqdm import tqdm

    wall0, cpu0 = time.perf_counter(), time.process_time()
    world = build_world(cfg)
    for sub in ("rgb", "depth", "dynamic_mask", "semantic_mask"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    n_points = write_static_geometry(world, out)
    wall1, cpu1 = time.perf_counter(), time.process_time()
    rgb_lines = ["# color images", "# synthetic dgslam sequence", "# timestamp filename"]
    depth_lines = ["# depth maps", "# synthetic dgslam sequence", "# timestamp filename"]
    gt_lines = ["# ground truth trajectory (camera-to-world)", "# synthetic dgslam sequence", "# timestamp tx ty tz qx qy qz qw"]
    quats = rotmat_to_quat(torch.from_numpy(world.poses[:, :3, :3])).numpy()
    coverage = {name: [] for k, name in KIND_NAMES.items() if k > 0}
    coverage["dynamic"] = []
    coverage["valid_depth"] = []
    # PNG encoding and writing run in one background thread (OpenCV releases the GIL), overlapping the next render
    with ThreadPoolExecutor(1) as writer:
        pending = []
        for i in tqdm(range(cfg.num_frames), desc=f"synthetic {cfg.name}", unit="frame", disable=not progress):
            f = frame_images(world, i)
            ts = _ts(world.times[i])
            for sub, img in (("rgb", f.rgb), ("depth", f.depth), ("dynamic_mask", f.dynamic), ("semantic_mask", f.semantic)):
                pending.append(writer.submit(_png, out / sub / f"{ts}.png", img))
            rgb_lines.append(f"{ts} rgb/{ts}.png")
            depth_lines.append(f"{ts} depth/{ts}.png")
            t, q = world.poses[i, :3, 3], quats[i]
            gt_lines.append(ts + " " + " ".join(f"{x:.9f}" for x in (*t, *q)))
            for k, name in KIND_NAMES.items():
                if k > 0:
                    coverage[name].append(round(float((f.kind == k).mean()), 5))
            coverage["dynamic"].append(round(float((f.dynamic > 0).mean()), 5))
            coverage["valid_depth"].append(round(float((f.depth > 0).mean()), 5))
            while len(pending) > 16:  # bound the queue (memory); re-raises a writer error
                pending.pop(0).result()
        for fut in pending:
            fut.result()
    if timings is not None:
        timings.update(setup_wall=wall1 - wall0, setup_cpu=cpu1 - cpu0, frames_wall=time.perf_counter() - wall1, frames_cpu=time.process_time() - cpu1)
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
        "config": to_dict(cfg),
    }
    write_json_atomic(out / "manifest.json", manifest)
    return manifest


def generate_sequence(cfg: SyntheticPreset, out_dir: str | os.PathLike, overwrite: bool = False, progress: bool = True) -> Path:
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
        write_sequence(cfg, tmp, progress)
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return out
