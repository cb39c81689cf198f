"""The realistic synthetic sensor (``sensor.profile: realistic``) against analytic references.

Motion blur (a moving edge's ramp width), rolling shutter (a vertical edge's shear under pure yaw), the
depth stream's own timestamps and their association, the ideal profile reproducing generator 1.2's frames
byte for byte, exact ground truth under the realistic profile, the Kinect depth model (disparity steps,
projector shadow width, grazing and dark holes, flying pixels) and the colour pipeline (gain, vignetting,
signal-dependent noise, Bayer).
"""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
import pytest

from dgslam.config import ConfigError
from dgslam.data.synthetic import generate_sequence, load_preset
from dgslam.data.synthetic.config import SensorConfig
from dgslam.data.synthetic.depth_kinect import disparity_quantize, disparity_step, measure_depth_realistic, projector_shadow
from dgslam.data.synthetic.exposure import auto_exposure, measure_color_realistic, vignette
from dgslam.data.synthetic.generate import build_world, depth_view, frame_images
from dgslam.data.synthetic.preset import realistic_keys
from dgslam.data.synthetic.mesh import concat, quad
from dgslam.data.synthetic.render import Renderer, RenderOutput
from dgslam.data.synthetic.scene import StaticScene
from dgslam.data.synthetic.shutter import expose_colour, row_offsets, subframe_offsets
from dgslam.data.synthetic.texture import Materials, SolidTexture
from dgslam.data.tum import TUMSequence
from dgslam.geometry.camera import Intrinsics

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / "tests" / "data" / "synthetic_ideal_v1.2.npz"
INTR = Intrinsics(fx=200.0, fy=200.0, cx=79.5, cy=59.5, width=160, height=120)


# ----------------------------------------------------------------------------- a two-plane test scene
def edge_scene(z_front: float = 2.0, z_back: float = 4.0) -> Renderer:
    """A white plane covering x < 0 at depth ``z_front`` in front of a black one at ``z_back`` (camera at the
    origin looking along +z, OpenCV axes): a vertical edge at the image column of x = 0. Uniform albedo."""
    front = quad([-20, -20, z_front], [0, -20, z_front], [0, 20, z_front], [-20, 20, z_front])
    back = quad([-20, -20, z_back], [20, -20, z_back], [20, 20, z_back], [-20, 20, z_back])
    mesh, part = concat([front, back])
    material = np.array([0, 1])[part]
    mats = Materials(
        base=np.array([[0.9, 0.9, 0.9], [0.05, 0.05, 0.05]], np.float32), second=np.array([[0.9, 0.9, 0.9], [0.05, 0.05, 0.05]], np.float32),
        contrast=np.zeros(2, np.float32), freq=np.ones(2, np.float32), pattern=np.zeros(2, np.int64),
    )  # fmt: skip
    static = StaticScene(mesh, material, part, ["front", "back"])
    return Renderer(static, mats, SolidTexture(0), light=np.array([0.0, 0.0, -50.0]))


def moving_path(velocity=(0.0, 0.0, 0.0), yaw_rate: float = 0.0):
    """Camera-to-world poses at times t: position velocity * t, yaw (about camera y) yaw_rate * t radians."""

    def path(t):
        t = np.atleast_1d(np.asarray(t, float))
        T = np.tile(np.eye(4), (len(t), 1, 1))
        a = yaw_rate * t
        T[:, 0, 0], T[:, 0, 2], T[:, 2, 0], T[:, 2, 2] = np.cos(a), np.sin(a), -np.sin(a), np.cos(a)
        T[:, :3, 3] = np.asarray(velocity)[None] * t[:, None]
        return T

    return path


def edge_columns(lum: np.ndarray, level: float) -> np.ndarray:
    """Per row, the sub-pixel column where a falling-left-to-right profile crosses ``level`` (linear interpolation)."""
    out = []
    for row in lum:
        i = int(np.argmax(row < level))
        out.append(i - 1 + (row[i - 1] - level) / (row[i - 1] - row[i]))
    return np.array(out)


# ----------------------------------------------------------------------------- timing
def test_row_and_subframe_times():
    r = row_offsets(5, 0.02)
    assert r[0] == pytest.approx(-0.01) and r[2] == 0.0 and r[-1] == pytest.approx(0.01)
    s = subframe_offsets(4, 0.02)
    assert np.allclose(s, [-0.0075, -0.0025, 0.0025, 0.0075])
    assert np.allclose(subframe_offsets(1, 0.02), [0.0])


def test_motion_blur_ramp_width_matches_the_exposure():
    """A camera translating sideways at v smears the edge at depth z into a ramp fx v E / z pixels wide (linear light)."""
    renderer = edge_scene()
    v, E, z = 0.5, 0.02, 2.0
    L = INTR.fx * v * E / z  # 10 px
    out = expose_colour(renderer, moving_path((v, 0, 0)), lambda t: None, INTR, 0.0, E, 0.0, 2.2, 1.0, 64)
    assert out.subframes == int(np.ceil(L / 1.0))
    lum = out.linear[40:80].mean(-1)
    hi, lo = lum[:, :40].mean(), lum[:, -20:].mean()
    u90 = edge_columns(lum, lo + 0.9 * (hi - lo)).mean()
    u10 = edge_columns(lum, lo + 0.1 * (hi - lo)).mean()
    assert u10 - u90 == pytest.approx(0.8 * L, abs=1.0)  # a linear ramp of width L rises 10 -> 90 % over 0.8 L
    # no visible steps: between neighbouring pixels the ramp moves by at most one sub-frame's share (+ the edge pixel's)
    prof = (lum[0] - lo) / (hi - lo)
    assert np.abs(np.diff(prof)).max() <= 1.0 / out.subframes + 0.02
    # the still camera gives a sharp edge
    still = expose_colour(renderer, moving_path(), lambda t: None, INTR, 0.0, E, 0.0, 2.2, 1.0, 64)
    assert still.subframes == 1
    sl = still.linear[60].mean(-1)
    assert ((sl > lo + 0.1 * (hi - lo)) & (sl < lo + 0.9 * (hi - lo))).sum() <= 1


def test_rolling_shutter_shears_a_vertical_edge_under_yaw():
    """Row r is seen at readout (r / (H - 1) - 1/2) s: under a yaw rate w the edge sits at cx + fx tan(-w t_r) (x = 0 plane)."""
    renderer = edge_scene()
    w, R = np.deg2rad(60.0), 0.03
    out = expose_colour(renderer, moving_path(yaw_rate=w), lambda t: None, INTR, 0.0, 0.0, R, 2.2, 1.0, 64)
    lum = out.linear.mean(-1)
    hi, lo = lum[:, :20].mean(), lum[:, -20:].mean()
    cols = edge_columns(lum, 0.5 * (hi + lo))
    t_r = row_offsets(INTR.height, R)
    # the camera turned by a = w t about its y axis, so the edge (world x = 0) is at camera x/z = -tan(a). Pixels are
    # point samples: each row's crossing is within a pixel of the true edge, and a line through all rows recovers it
    expected = INTR.cx + INTR.fx * np.tan(-w * t_r)
    assert np.abs(cols - expected).max() <= 1.0
    slope, _ = np.polyfit(np.arange(INTR.height), cols, 1)
    shear = slope * (INTR.height - 1)
    want = INTR.fx * (np.tan(-w * t_r[-1]) - np.tan(-w * t_r[0]))
    assert shear == pytest.approx(want, rel=0.03)
    assert abs(want) > 5  # the shear is large enough to see (6.3 px here)
    gs = expose_colour(renderer, moving_path(yaw_rate=w), lambda t: None, INTR, 0.0, 0.0, 0.0, 2.2, 1.0, 64)  # global shutter
    assert np.ptp(edge_columns(gs.linear.mean(-1), 0.5 * (hi + lo))) < 1e-3


# ----------------------------------------------------------------------------- sequences
SMALL = ["sensor.width=160", "sensor.height=120", "static_points_spacing=0.03", "num_frames=6"]


@pytest.fixture(scope="module")
def realistic_seq(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("syn_real") / "crowd"
    generate_sequence(load_preset("crowd", SMALL), out, progress=False)
    return out


def read_times(path: Path) -> list[tuple[float, str]]:
    rows = [l.split() for l in path.read_text().splitlines() if l and not l.startswith("#")]
    return [(float(r[0]), r[1]) for r in rows]


def test_depth_stream_has_its_own_times_and_the_loader_associates_them(realistic_seq):
    m = json.loads((realistic_seq / "manifest.json").read_text())
    s = SensorConfig()
    assert m["sensor"]["profile"] == "realistic" and m["config"]["sensor"]["profile"] == "realistic"
    rgb, depth = read_times(realistic_seq / "rgb.txt"), read_times(realistic_seq / "depth.txt")
    dt = np.array([d[0] - c[0] for c, d in zip(rgb, depth)]) * 1000
    assert np.allclose(dt, m["sensor"]["depth_minus_colour_ms"], atol=2e-3)
    assert np.all(np.abs(dt - s.depth_offset_ms) <= 3 * s.depth_jitter_ms + 1e-3) and np.std(dt) > 0
    for t, name in depth:  # the files carry their own timestamps
        assert Path(name).stem == f"{t:.6f}" and (realistic_seq / name).is_file()
    seq = TUMSequence(realistic_seq, max_dt=0.02)
    assert len(seq) == len(rgb)
    for i, rec in enumerate(seq.records):
        assert rec.depth_path.name == Path(depth[i][1]).name  # each colour frame's own depth frame
        want = cv2.imread(str(realistic_seq / depth[i][1]), cv2.IMREAD_UNCHANGED).astype(np.float32) / 5000.0
        assert np.array_equal(seq[i].depth, want)
    # a tolerance below the offset finds no pair
    with pytest.raises(Exception, match="(?i)associat|no .*pair|empty"):
        TUMSequence(realistic_seq, max_dt=0.001)


def test_manifest_records_profile_and_values_used(realistic_seq):
    m = json.loads((realistic_seq / "manifest.json").read_text())
    used = m["sensor"]["values_used"]
    assert set(realistic_keys()) <= set(used) and "color_noise" not in used
    assert len(m["sensor"]["subframes_per_frame"]) == 6 and len(m["sensor"]["gain_per_frame"]) == 6
    ideal = load_preset("crowd", SMALL + ["sensor.profile=ideal"])
    from dgslam.data.synthetic.preset import sensor_values_used

    assert not set(realistic_keys()) & set(sensor_values_used(ideal.sensor))
    assert {"exposure_ms", "readout_ms", "depth_offset_ms", "gamma", "disparity_subpixel"} <= realistic_keys()


def test_ideal_profile_reproduces_generator_1_2_frames(tmp_path):
    """Frames of generator 1.2 (committed in tests/data, made before the realistic sensor existed) come back: masks
    and files byte for byte; colour and depth byte for byte on the library versions that made the reference, and
    within one unit of rounding on at most 0.1 % of the values on others (a fresh install on 16 Dec 2026, numpy 2.4.6
    and OpenCV 5.1.0, rounds 0.02-0.06 % of them one unit the other way; a change of the generator moves far more)."""
    ref = np.load(REFERENCE)
    for preset in ("crowd", "walking_rpy"):
        ov = [str(x) for x in ref[f"{preset}/overrides"]]
        out = tmp_path / preset
        generate_sequence(load_preset(preset, ["sensor.profile=ideal"] + ov), out, progress=False)
        for sub in ("rgb", "depth", "dynamic_mask", "semantic_mask"):
            ims = np.stack([cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in sorted((out / sub).glob("*.png"))])
            want = ref[f"{preset}/{sub}"]
            if sub in ("dynamic_mask", "semantic_mask"):
                assert np.array_equal(ims, want), (preset, sub)
                continue
            assert ims.shape == want.shape and ims.dtype == want.dtype, (preset, sub)
            d = np.abs(ims.astype(np.int64) - want.astype(np.int64))
            assert d.max() <= 1 and (d > 0).mean() <= 1e-3, (preset, sub, int(d.max()), float((d > 0).mean()))
        for f in ("rgb.txt", "depth.txt", "groundtruth.txt"):
            assert (out / f).read_text() == str(ref[f"{preset}/{f}"]), (preset, f)


@pytest.fixture(scope="module")
def realistic_world():
    return build_world(load_preset("crowd", SMALL))


def test_realistic_ground_truth_is_exact(realistic_world, realistic_seq):
    """Noise-free depth of static pixels at the depth frame's time, back-projected with the pose at that time,
    lies on the static mesh; the colour-time pose (ground truth) does not fit it as well."""
    w = realistic_world
    mesh = o3d.t.geometry.TriangleMesh.from_legacy(o3d.io.read_triangle_mesh(str(realistic_seq / "static_mesh.ply")))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(mesh)
    v, u = np.mgrid[0 : INTR.height, 0 : INTR.width].astype(float)
    intr = w.intr
    worst_true, worst_colour_pose = 0.0, 0.0
    for i in (1, 4):
        r = depth_view(w, i)
        ok = (r.kind == 0) & (r.depth > 0)
        z = r.depth[ok].astype(float)
        pc = np.stack([(u[ok] - intr.cx) / intr.fx * z, (v[ok] - intr.cy) / intr.fy * z, z], 1)
        for T, slot in ((w.pose_at(w.depth_times[i])[0], "true"), (w.poses[i], "colour")):
            pw = pc @ T[:3, :3].T + T[:3, 3]
            d = scene.compute_distance(o3d.core.Tensor(pw.astype(np.float32))).numpy()
            if slot == "true":
                worst_true = max(worst_true, float(np.percentile(d, 99.9)))
            else:
                worst_colour_pose = max(worst_colour_pose, float(np.median(d)))
    assert worst_true < 1e-3
    assert worst_colour_pose > 2 * worst_true
    # ground truth = the camera path at the colour timestamps, and the groundtruth.txt rows hold them
    assert np.allclose(w.poses, w.pose_at(w.times), atol=1e-12)
    gt = np.loadtxt(realistic_seq / "groundtruth.txt")
    assert np.allclose(gt[:, 1:4], w.poses[:, :3, 3], atol=1e-8)


def test_dynamic_mask_is_at_the_colour_instant():
    """With a global shutter, the mask of a blurred frame is exactly the kind map of the mid-exposure render."""
    cfg = load_preset("crowd", SMALL + ["sensor.readout_ms=0", "sensor.exposure_ms=20"])
    w = build_world(cfg)
    from dgslam.data.synthetic.generate import render_view

    for i in (2, 5):
        f = frame_images(w, i)
        assert f.subframes > 1
        assert np.array_equal(f.dynamic > 0, render_view(w, i).kind > 0)
    # no exposure time and no readout: one snapshot, whose labels are the global-shutter render's
    w0 = build_world(load_preset("crowd", SMALL + ["sensor.readout_ms=0", "sensor.exposure_ms=0"]))
    f = frame_images(w0, 3)
    assert f.subframes == 1 and f.dynamic.any()
    assert np.array_equal(f.dynamic > 0, render_view(w0, 3).kind > 0)


# ----------------------------------------------------------------------------- the depth sensor
def flat_render(z: np.ndarray, normal=(0.0, 0.0, -1.0), material: int = 0) -> RenderOutput:
    H, W = z.shape
    n = np.broadcast_to(np.asarray(normal, np.float32), (H, W, 3)).copy()
    d = np.zeros((H, W, 3), np.float32)
    d[..., 2] = 1.0
    return RenderOutput(z.astype(np.float32), np.zeros((H, W), np.int8), np.zeros((H, W), np.int32), np.zeros((H, W, 3), np.float32), n, np.full((H, W), material, np.int64), d)


def quiet(**kw) -> SensorConfig:
    base = dict(depth_border=[0, 0, 0, 0], random_dropout_prob=0.0, edge_dropout_prob=0.0, flying_pixel_prob=0.0, dark_return=0.0, projector_shadow=False)
    base.update(kw)
    return SensorConfig(**base)


def test_disparity_quantisation_step_grows_with_depth_squared():
    cfg = SensorConfig()
    fb = cfg.disparity_focal_px * cfg.disparity_baseline
    for z0 in (1.0, 2.0, 3.0):
        z = np.linspace(z0 * 0.97, z0 * 1.03, 20001)
        levels = np.unique(np.round(disparity_quantize(z, cfg), 9))
        step = np.diff(levels).min()
        assert step == pytest.approx(z0**2 * 0.97**2 / (fb * cfg.disparity_subpixel), rel=0.05)
        assert disparity_step(z0, cfg) == pytest.approx(z0**2 / (fb * 8))
    cfg = quiet(noise=False)
    z = np.full((10, 10), 2.0)
    d = measure_depth_realistic(flat_render(z), cfg, np.random.default_rng(0), np.ones(1), np.zeros(1, bool), 500.0) / 5000.0
    assert np.allclose(d, disparity_quantize(np.array(2.0), cfg), atol=1e-4)


def test_projector_shadow_width_is_fx_b_inverse_depth_difference():
    z = np.full((4, 200), 3.0)
    z[:, :80] = 1.0  # a near surface left of column 80
    fx, b = 500.0, 0.075
    sh = projector_shadow(z, fx, b)
    width = fx * b * (1 / 1.0 - 1 / 3.0)  # 25 px
    cols = np.flatnonzero(sh[0])
    assert cols.min() == 80 and abs(len(cols) - width) <= 1.5  # half a pixel of tolerance in the running maximum
    assert not sh[:, :80].any()  # the near surface itself is lit
    flat = np.full((4, 200), 2.0)
    assert not projector_shadow(flat, fx, b).any()


def test_grazing_and_dark_surfaces_lose_readings_flying_pixels_mix_depths():
    H, W = 60, 80
    rng = np.random.default_rng(1)
    z = np.full((H, W), 2.0)
    facing = measure_depth_realistic(flat_render(z), quiet(), rng, np.ones(1), np.zeros(1, bool), 100.0)
    n = (np.sin(np.deg2rad(85)), 0.0, -np.cos(np.deg2rad(85)))  # seen 85 degrees off the normal
    grazing = measure_depth_realistic(flat_render(z, n), quiet(), rng, np.ones(1), np.zeros(1, bool), 100.0)
    assert (facing == 0).mean() == 0 and (grazing == 0).mean() == 1
    dark = measure_depth_realistic(flat_render(z), quiet(dark_return=0.03), rng, np.array([0.05]), np.zeros(1, bool), 100.0)
    bright = measure_depth_realistic(flat_render(z), quiet(dark_return=0.03), rng, np.array([0.9]), np.zeros(1, bool), 100.0)
    assert (dark == 0).mean() > 0.4 and (bright == 0).mean() == 0  # return 0.05/4 = 0.0125 < 0.03: lost more often than not
    glossy = measure_depth_realistic(flat_render(z), quiet(), rng, np.ones(1), np.ones(1, bool), 100.0)
    assert (glossy == 0).mean() == 1  # head-on on a glossy surface: saturated
    step = np.full((H, W), 3.0)
    step[:, : W // 2] = 1.5
    fly = measure_depth_realistic(flat_render(step), quiet(flying_pixel_prob=1.0, noise=True, depth_sigma_base=0.0, depth_sigma_quad=0.0), rng, np.ones(1), np.zeros(1, bool), 100.0) / 5000.0
    mid = (fly > 1.6) & (fly < 2.9)
    assert mid.any() and set(np.flatnonzero(mid.any(0))) <= {W // 2 - 1, W // 2}


# ----------------------------------------------------------------------------- the colour camera
def test_colour_pipeline_gain_vignetting_noise_and_bayer():
    H, W = 64, 96
    flat = np.full((H, W, 3), 0.2, np.float32)
    cfg = SensorConfig(vignetting=0.0, optics_blur_px=0.0, bayer=False, noise=False, gamma=1.0, sharpen=0.0)
    out = measure_color_realistic(flat, 2.0, cfg, np.random.default_rng(0))
    assert np.all(out == round(255 * 0.4))  # gain 2 on a linear camera
    v = vignette(H, W, 0.3)
    assert v[H // 2, W // 2] == pytest.approx(1.0, abs=0.01) and v[0, 0] == pytest.approx(0.7) and v[-1, -1] == pytest.approx(0.7)
    # shot + read noise: the std grows as sqrt(shot^2 x + read^2) (8-bit linear units)
    cfg = SensorConfig(vignetting=0.0, optics_blur_px=0.0, bayer=False, noise=True, gamma=1.0, shot_noise=6.0, read_noise=1.0, sharpen=0.0)
    for x in (0.1, 0.6):
        o = measure_color_realistic(np.full((200, 200, 3), x, np.float32), 1.0, cfg, np.random.default_rng(3)).astype(float)
        assert o.std() == pytest.approx(np.sqrt(36 * x + 1), rel=0.06)
    # Bayer mosaic + demosaic keeps a flat colour
    cfg = SensorConfig(vignetting=0.0, optics_blur_px=0.0, bayer=True, noise=False, gamma=2.2)
    col = np.array([0.1, 0.3, 0.6], np.float32)
    o = measure_color_realistic(np.broadcast_to(col, (H, W, 3)).copy(), 1.0, cfg, np.random.default_rng(0))
    assert np.abs(o[4:-4, 4:-4].astype(float) - 255 * col ** (1 / 2.2)).max() <= 1.0  # (sharpening leaves flat areas alone)
    # edge enhancement: an unsharp mask overshoots on both sides of a step by amount * (step - blurred step)
    step = np.full((H, W, 3), 0.2, np.float32)
    step[:, W // 2 :] = 0.6
    cfg = SensorConfig(vignetting=0.0, optics_blur_px=0.0, bayer=False, noise=False, gamma=1.0, sharpen=1.0, sharpen_px=1.0)
    o = measure_color_realistic(step, 1.0, cfg, np.random.default_rng(0))[H // 2, :, 0].astype(float)
    ref = cv2.GaussianBlur(step[..., 0], (0, 0), 1.0, borderType=cv2.BORDER_REFLECT)[H // 2]
    want = step[H // 2, :, 0] + (step[H // 2, :, 0] - ref)
    assert np.abs(o - np.round(255 * want)).max() <= 1.0
    assert o[W // 2] > 255 * 0.6 + 10 and o[W // 2 - 1] < 255 * 0.2 - 10


def test_auto_exposure_reacts_to_brightness_and_settles():
    cfg = SensorConfig(ae_drift=0.0, vignetting=0.0)
    dim, bright = np.full((8, 8, 3), 0.05, np.float32), np.full((8, 8, 3), 0.4, np.float32)
    g = auto_exposure([dim] * 10 + [bright] * 30, cfg, np.random.default_rng(0))
    out = lambda gain, lin: float((gain * lin[0, 0, 0]) ** (1 / cfg.gamma))  # noqa: E731
    assert out(g[0], dim) == pytest.approx(cfg.ae_target, rel=1e-3)  # settled on the first frame
    assert out(g[10], bright) > cfg.ae_target * 1.5  # the scene got brighter: overexposed at first
    assert g[20] < g[11] < g[10]  # the gain comes down ...
    assert out(g[-1], bright) == pytest.approx(cfg.ae_target, rel=0.02)  # ... to the target
    drift = auto_exposure([dim] * 40, SensorConfig(ae_drift=0.05), np.random.default_rng(0))
    assert np.std(np.diff(np.log(drift))) > 0.02  # hunting


@pytest.mark.parametrize(
    "override, key",
    [
        ("sensor.exposure_ms=-1", "sensor.exposure_ms"),
        ("sensor.blur_step_px=0", "sensor.blur_step_px"),
        ("sensor.depth_offset_ms=15", "sensor.depth_offset_ms"),
        ("sensor.ae_gain_range=[2.0, 1.0]", "sensor.ae_gain_range"),
        ("sensor.grazing_angle=[80.0, 70.0]", "sensor.grazing_angle"),
        ("sensor.vignetting=1.0", "sensor.vignetting"),
        ("sensor.depth_border=[1, 2, 3]", "sensor.depth_border"),
        ("sensor.profile=fancy", "sensor.profile"),
    ],
)
def test_bad_sensor_values_name_the_key(override, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        load_preset("static", [override])


def test_unknown_glossy_object_is_named():
    with pytest.raises(ConfigError, match="glossy_objects.*teapot"):
        build_world(load_preset("static", SMALL + ["sensor.glossy_objects=[teapot]"]))


@pytest.mark.parametrize("preset", ["walking_halfsphere", "rpy_fast"])
def test_batched_camera_path_matches_the_per_time_one(preset):
    w = build_world(load_preset(preset, ["sensor.profile=ideal", "sensor.width=32", "sensor.height=24"]))
    t = np.linspace(-0.05, 3.0, 301)  # also just before the first frame (the first exposure)
    assert np.abs(w.path(t) - w.path.batch(t)).max() < 1e-12
    assert np.all(np.isfinite(w.path(np.array([-0.03]))))


def test_worker_processes_write_the_same_files(tmp_path):
    import hashlib

    from dgslam.data.synthetic.generate import write_sequence

    cfg = load_preset("crowd", ["sensor.width=64", "sensor.height=48", "static_points_spacing=0.1", "num_frames=24"])
    hashes = []
    for workers in (1, 2):
        out = tmp_path / f"w{workers}"
        out.mkdir()
        t: dict = {}
        write_sequence(cfg, out, progress=False, timings=t, workers=workers)
        assert t["workers"] == workers
        hashes.append({str(p.relative_to(out)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(out.rglob("*")) if p.is_file()})
    assert hashes[0] == hashes[1] and len(hashes[0]) == 4 * 24 + 6


def test_room_clutter_lies_on_the_tables_and_texture_contrast_flattens_the_room():
    base = build_world(load_preset("rpy_fast", ["sensor.profile=ideal", "sensor.width=64", "sensor.height=48", "room.clutter=0"]))
    cl = build_world(load_preset("rpy_fast", ["sensor.profile=ideal", "sensor.width=64", "sensor.height=48", "room.clutter=12"]))
    names = np.array(cl.static.names)[cl.static.obj]
    items = np.isin(names, ["paper", "desk_item"])
    assert items.any() and not np.isin(np.array(base.static.names)[base.static.obj], ["paper", "desk_item"]).any()
    v = cl.static.mesh.vertices[cl.static.mesh.triangles[items].reshape(-1)]
    assert v[:, 2].min() > 0.72 - 1e-6 and v[:, 2].max() < 0.75 + 0.13  # on a table top (0.72 / 0.75 m), at most 12 cm tall
    # the rest of the room keeps its materials
    nm = len(base.renderer.materials.base)
    assert np.array_equal(base.renderer.materials.base, cl.renderer.materials.base[:nm])  # clutter materials come after
    assert cl.static.names[: len(base.static.names)] == base.static.names
    # texture_contrast 0: every room surface is one flat colour (its base), the actors keep theirs
    flat = build_world(load_preset("walking_xyz", ["sensor.profile=ideal", "sensor.width=64", "sensor.height=48", "room.texture_contrast=0"]))
    m = flat.renderer.materials
    ids = np.unique(flat.static.material)
    assert np.all(m.contrast[ids] == 0) and np.allclose(m.second[ids], m.base[ids])
    others = np.setdiff1d(np.arange(len(m.base)), ids)
    assert len(others) and np.any(m.contrast[others] > 0)
