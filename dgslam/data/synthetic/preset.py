"""Synthetic presets: find a preset's YAML file, load it with overrides, check the values the types cannot, and
what a preset's sensor reads (the generator, ``generate.py``, renders what a preset describes)."""
from __future__ import annotations

import os
from pathlib import Path

from dgslam.config import ConfigError, field_comments, load_typed, to_dict
from dgslam.data.synthetic.config import SensorConfig, SyntheticPreset
from dgslam.geometry.camera import Intrinsics

PRESET_DIR = Path(__file__).resolve().parents[3] / "configs" / "synthetic"
TUM_FR3 = Intrinsics(fx=535.4, fy=539.2, cx=320.1, cy=247.6, width=640, height=480)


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
    for k in ("exposure_ms", "readout_ms", "depth_jitter_ms", "ae_drift", "shot_noise", "read_noise", "optics_blur_px",
              "dark_return", "hole_blob_px"):
        positive(f"sensor.{k}", getattr(s, k), strict=False)
    for k in ("blur_step_px", "max_subframes", "gamma", "disparity_focal_px", "disparity_baseline", "disparity_subpixel"):
        positive(f"sensor.{k}", getattr(s, k))
    half = 500.0 / s.fps
    if abs(s.depth_offset_ms) + 3 * s.depth_jitter_ms >= half:
        bad("sensor.depth_offset_ms", s.depth_offset_ms, f"|offset| + 3 x depth_jitter_ms under half a frame period ({half:.1f} ms), so each colour frame's depth is its own")
    for k in ("ae_target", "ae_rate", "flying_pixel_prob", "glossy_dropout_prob"):
        if not 0 <= getattr(s, k) <= 1:
            bad(f"sensor.{k}", getattr(s, k), "a number in [0, 1]")
    if not 0 <= s.vignetting < 1:
        bad("sensor.vignetting", s.vignetting, "a number in [0, 1)")
    if len(s.ae_gain_range) != 2 or not 0 < s.ae_gain_range[0] <= s.ae_gain_range[1]:
        bad("sensor.ae_gain_range", s.ae_gain_range, "[min, max] with 0 < min <= max")
    if len(s.depth_border) != 4 or min(s.depth_border) < 0:
        bad("sensor.depth_border", s.depth_border, "[left, top, right, bottom] pixels >= 0")
    if len(s.grazing_angle) != 2 or not 0 <= s.grazing_angle[0] < s.grazing_angle[1] <= 90:
        bad("sensor.grazing_angle", s.grazing_angle, "[start, full] degrees with 0 <= start < full <= 90")
    if not 0 <= s.glossy_angle <= 90:
        bad("sensor.glossy_angle", s.glossy_angle, "degrees in [0, 90]")
    c = cfg.camera
    for k in ("center", "look_at", "trans_amplitude", "rot_amplitude"):
        vec3(f"camera.{k}", getattr(c, k))
    for k in ("trans_speed", "rot_speed", "speed_variation"):
        positive(f"camera.{k}", getattr(c, k), strict=False)
    positive("camera.components", c.components)
    vec3("room.size", cfg.room.size)
    positive("room.texture_scale", cfg.room.texture_scale)
    positive("room.texture_contrast", cfg.room.texture_contrast, strict=False)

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


def realistic_keys() -> set[str]:
    """Names of the ``sensor`` keys that only the realistic profile reads (documented "[realistic]")."""
    return {k for k, doc in field_comments(SensorConfig).items() if doc.startswith("[realistic]")}


def sensor_values_used(s: SensorConfig) -> dict:
    """The sensor keys the profile of ``s`` reads, with their values (for the manifest)."""
    d = to_dict(s)
    if s.profile == "ideal":
        return {k: v for k, v in d.items() if k not in realistic_keys()}
    return {k: v for k, v in d.items() if k != "color_noise"}
