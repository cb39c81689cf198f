"""Synthetic generator: geometry against the static cloud, exact dynamic masks, frame-to-frame agreement,
prior vs dynamic labels, determinism, cache, TUM loader, presets.

Sequences are tiny (few frames, reduced resolution) and generated once per session.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import re
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from dgslam.config import ConfigError, field_comments
from dgslam.data.synthetic import PRESET_DIR, build_world, ensure_sequence, frame_images, generate_sequence, load_preset, render_view
from dgslam.data.synthetic import config as syncfg
from dgslam.data.synthetic.actors import KIND_BALLOON, KIND_BOX, KIND_PERSON
from dgslam.data.synthetic.render import merge_parts
from dgslam.data.synthetic.sensor import depth_sigma
from dgslam.data.synthetic.texture import SolidTexture

ROOT = Path(__file__).resolve().parents[1]
PRESETS = sorted(p.stem for p in PRESET_DIR.glob("*.yaml") if not p.stem.startswith("_"))
# the geometry and noise-model tests below check the ideal sensor (exact instants, generator 1.2's noise);
# the realistic sensor has its own tests (tests/test_synthetic_sensor.py)
SMALL = ["sensor.profile=ideal", "sensor.width=160", "sensor.height=120", "static_points_spacing=0.03"]
CROWD_OV = SMALL + ["num_frames=12"]


# ----------------------------------------------------------------------------- helpers (independent of the generator)
def read_list(path: Path) -> list[tuple[str, str]]:
    rows = [l.split() for l in path.read_text().splitlines() if l and not l.startswith("#")]
    return [(r[0], r[1]) for r in rows]


def read_poses(path: Path) -> np.ndarray:
    a = np.loadtxt(path, comments="#")
    T = np.tile(np.eye(4), (len(a), 1, 1))
    T[:, :3, :3] = Rotation.from_quat(a[:, 4:8]).as_matrix()  # scipy: x y z w, like TUM
    T[:, :3, 3] = a[:, 1:4]
    return T


def read_intrinsics(seq: Path):
    m = json.loads((seq / "manifest.json").read_text())
    k = m["intrinsics"]
    return k["fx"], k["fy"], k["cx"], k["cy"], k["width"], k["height"], m["depth_scale"]


def backproject_world(depth_m: np.ndarray, T_wc: np.ndarray, intr) -> np.ndarray:
    fx, fy, cx, cy = intr[:4]
    H, W = depth_m.shape
    v, u = np.mgrid[0:H, 0:W].astype(float)
    pc = np.stack([(u - cx) / fx * depth_m, (v - cy) / fy * depth_m, depth_m], -1)
    return pc @ T_wc[:3, :3].T + T_wc[:3, 3]


def tree_hash(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="session")
def crowd_seq(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("syn") / "crowd"
    generate_sequence(load_preset("crowd", CROWD_OV), out, progress=False)
    return out


@pytest.fixture(scope="session")
def near_seq(tmp_path_factory) -> Path:
    """walking_xyz with the camera moved towards the back wall: static surfaces at 1.5-3.5 m."""
    out = tmp_path_factory.mktemp("syn") / "near"
    ov = SMALL + ["num_frames=8", "camera.center=[3.0,2.0,1.3]", "camera.look_at=[3.0,5.0,0.8]"]
    generate_sequence(load_preset("walking_xyz", ov), out, progress=False)
    return out


@pytest.fixture(scope="session")
def crowd_world():
    return build_world(load_preset("crowd", CROWD_OV))


# ----------------------------------------------------------------------------- layout
def test_layout_and_manifest(crowd_seq):
    for f in ("rgb.txt", "depth.txt", "groundtruth.txt", "static_points.ply", "static_mesh.ply", "manifest.json"):
        assert (crowd_seq / f).is_file(), f
    m = json.loads((crowd_seq / "manifest.json").read_text())
    assert m["preset"] == "crowd" and m["seed"] == 0 and m["num_frames"] == 12 and m["depth_scale"] == 5000.0
    assert set(m["intrinsics"]) == {"fx", "fy", "cx", "cy", "width", "height"}
    assert "generator_version" in m
    rgb = read_list(crowd_seq / "rgb.txt")
    assert len(rgb) == 12 and len(read_poses(crowd_seq / "groundtruth.txt")) == 12
    for ts, name in rgb:
        stem = Path(name).name
        im = cv2.imread(str(crowd_seq / name), cv2.IMREAD_UNCHANGED)
        d = cv2.imread(str(crowd_seq / "depth" / stem), cv2.IMREAD_UNCHANGED)
        dm = cv2.imread(str(crowd_seq / "dynamic_mask" / stem), cv2.IMREAD_UNCHANGED)
        sm = cv2.imread(str(crowd_seq / "semantic_mask" / stem), cv2.IMREAD_UNCHANGED)
        assert im.shape == (120, 160, 3) and im.dtype == np.uint8
        assert d.shape == (120, 160) and d.dtype == np.uint16
        assert dm.dtype == np.uint8 and sm.dtype == np.uint8 and set(np.unique(dm)) <= {0, 255} and set(np.unique(sm)) <= {0, 255}
        z = d[d > 0] / 5000.0
        assert z.min() >= 0.4 - 0.01 and z.max() <= 6.0 + 0.01  # sensor range (plus noise)
    # intrinsics are fr3 scaled to 160 x 120 with the pixel-centre convention
    fx, fy, cx, cy, W, H, _ = read_intrinsics(crowd_seq)
    assert (W, H) == (160, 120)
    assert fx == pytest.approx(535.4 / 4) and cx == pytest.approx((320.1 + 0.5) / 4 - 0.5)


# ----------------------------------------------------------------------------- geometry
@pytest.mark.parametrize("which", ["near", "crowd"])
def test_static_pixels_land_on_static_cloud(which, request):
    crowd_seq = request.getfixturevalue(f"{which}_seq")
    pcd = o3d.io.read_point_cloud(str(crowd_seq / "static_points.ply"))
    P, N = np.asarray(pcd.points), np.asarray(pcd.normals)
    assert len(P) > 50_000 and pcd.has_normals()
    tree = cKDTree(P)
    intr = read_intrinsics(crowd_seq)
    poses = read_poses(crowd_seq / "groundtruth.txt")
    d_static, d_dyn, z_all = [], [], []
    for i, (_, name) in enumerate(read_list(crowd_seq / "depth.txt")):
        z = cv2.imread(str(crowd_seq / name), cv2.IMREAD_UNCHANGED) / intr[6]
        dyn = cv2.imread(str(crowd_seq / "dynamic_mask" / Path(name).name), cv2.IMREAD_UNCHANGED) > 0
        X = backproject_world(z, poses[i], intr)
        for sel, acc in (((z > 0) & ~dyn, d_static), ((z > 0) & dyn, d_dyn)):
            if sel.any():
                _, j = tree.query(X[sel])
                acc.append(np.abs(((X[sel] - P[j]) * N[j]).sum(1)))  # point-to-plane
                if acc is d_static:
                    z_all.append(z[sel])
    ds, zs = np.concatenate(d_static), np.concatenate(z_all)
    if which == "near":
        near2 = (zs > 1.5) & (zs < 2.5)
        assert near2.sum() > 1000
        assert np.median(ds[near2]) < 0.01  # within the depth noise at ~2 m (sigma ~ 6 mm)
    for lo in np.arange(1.0, 5.0, 0.5):  # per depth bin: the median of |N(0, sigma)| is 0.674 sigma (+ surface tilt)
        sel = (zs >= lo) & (zs < lo + 0.5)
        if sel.sum() > 300:
            sig = 0.0012 + 0.0019 * (lo + 0.5 - 0.4) ** 2
            assert 0.2 * sig < np.median(ds[sel]) < 0.674 * sig * 1.3 + 0.001, lo
    assert np.percentile(ds, 99) < 0.08
    if which == "crowd":
        dd = np.concatenate(d_dyn)
        assert len(dd) > 500 and np.median(dd) > 0.05  # moving objects are not in the static cloud


def _oracle_labels(world, i):
    """Geometry id of the nearest hit in ONE scene holding static and moving triangles (0 static, 1 moving)."""
    t = float(world.times[i] - world.times[0])
    geo = merge_parts([(kind, k + 1, a.parts(t)) for k, (kind, a) in enumerate(world.actors)])
    sc = o3d.t.geometry.RaycastingScene()
    g_static = sc.add_triangles(world.static.mesh.vertices.astype(np.float32), world.static.mesh.triangles.astype(np.uint32))
    g_dyn = sc.add_triangles(geo.mesh.vertices.astype(np.float32), geo.mesh.triangles.astype(np.uint32))
    K = world.intr
    T = world.poses[i]
    v, u = np.mgrid[0 : K.height, 0 : K.width].astype(float)
    d = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u)], -1) @ T[:3, :3].T
    rays = np.concatenate([np.broadcast_to(T[:3, 3], d.shape), d], -1).astype(np.float32)
    out = sc.cast_rays(o3d.core.Tensor(rays))
    gid = out["geometry_ids"].numpy()
    kind = np.zeros(gid.shape, np.int64)
    sel = gid == g_dyn
    kind[sel] = geo.kind[out["primitive_ids"].numpy()[sel]]
    return gid == g_dyn, kind, out["t_hit"].numpy(), g_static


def test_dynamic_mask_is_exactly_the_moving_objects(crowd_seq, crowd_world):
    names = [Path(n).name for _, n in read_list(crowd_seq / "rgb.txt")]
    total = 0
    for i in range(crowd_world.cfg.num_frames):
        dyn_oracle, _, t_hit, _ = _oracle_labels(crowd_world, i)
        mask = cv2.imread(str(crowd_seq / "dynamic_mask" / names[i]), cv2.IMREAD_UNCHANGED) > 0
        # pixels whose depth changes when the moving objects are removed
        static_only = render_view(crowd_world, i, dynamic=False).depth
        full = render_view(crowd_world, i).depth
        changed = np.abs(full - static_only) > 1e-5
        assert np.array_equal(mask, dyn_oracle), f"frame {i}: {np.sum(mask != dyn_oracle)} pixels differ from the one-scene oracle"
        assert np.array_equal(mask, changed), f"frame {i}"
        np.testing.assert_allclose(full, t_hit, rtol=1e-5, atol=1e-5)
        total += mask.sum()
    assert total > 0


def test_depth_matches_brute_force_ray_triangle_oracle(crowd_world):
    """Open3D's ray casting vs a plain Moller-Trumbore over every static triangle, on sampled pixels."""
    r = render_view(crowd_world, 3, dynamic=False)
    K, T = crowd_world.intr, crowd_world.poses[3]
    V, F = crowd_world.static.mesh.vertices, crowd_world.static.mesh.triangles
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    rng = np.random.default_rng(0)
    for u, v in zip(rng.integers(0, K.width, 40), rng.integers(0, K.height, 40)):
        d = T[:3, :3] @ np.array([(u - K.cx) / K.fx, (v - K.cy) / K.fy, 1.0])
        o = T[:3, 3]
        e1, e2 = b - a, c - a
        p = np.cross(d, e2)
        det = (e1 * p).sum(1)
        ok = np.abs(det) > 1e-12
        inv = np.where(ok, 1 / np.where(ok, det, 1), 0)
        s = o - a
        bu = (s * p).sum(1) * inv
        q = np.cross(s, e1)
        bv = (q @ d) * inv
        t = (e2 * q).sum(1) * inv
        hit = ok & (bu >= 0) & (bv >= 0) & (bu + bv <= 1) & (t > 0)
        assert hit.any()
        assert r.depth[v, u] == pytest.approx(t[hit].min(), abs=1e-4)  # t is camera z (direction has z = 1)


def test_consecutive_frames_agree_except_dynamic(crowd_seq):
    intr = read_intrinsics(crowd_seq)
    fx, fy, cx, cy, W, H, s = intr
    poses = read_poses(crowd_seq / "groundtruth.txt")
    names = [Path(n).name for _, n in read_list(crowd_seq / "rgb.txt")]
    load = lambda sub, n: cv2.imread(str(crowd_seq / sub / n), cv2.IMREAD_UNCHANGED)  # noqa: E731
    errs_static, errs_dyn, col_static = [], [], []
    for i in range(len(names) - 1):
        z0, z1 = load("depth", names[i]) / s, load("depth", names[i + 1]) / s
        m0, m1 = load("dynamic_mask", names[i]) > 0, load("dynamic_mask", names[i + 1]) > 0
        c0, c1 = load("rgb", names[i]).astype(float), load("rgb", names[i + 1]).astype(float)
        X = backproject_world(z0, poses[i], intr)
        T10 = np.linalg.inv(poses[i + 1])
        Xc = X @ T10[:3, :3].T + T10[:3, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            uu = np.round(fx * Xc[..., 0] / Xc[..., 2] + cx).astype(int)
            vv = np.round(fy * Xc[..., 1] / Xc[..., 2] + cy).astype(int)
        ok = (z0 > 0) & (Xc[..., 2] > 0) & (uu >= 0) & (uu < W) & (vv >= 0) & (vv < H)
        v0, u0 = np.nonzero(ok)
        u1, v1 = uu[ok], vv[ok]
        zt = z1[v1, u1]
        good = zt > 0
        rel = np.abs(Xc[..., 2][ok] - zt) / zt.clip(1e-3)
        stat = good & ~m0[v0, u0] & ~m1[v1, u1]
        dyn = good & m0[v0, u0]
        errs_static.append(rel[stat])
        errs_dyn.append(rel[dyn])
        col_static.append(np.abs(c0[v0, u0] - c1[v1, u1]).mean(1)[stat])
    es, ed = np.concatenate(errs_static), np.concatenate(errs_dyn)
    # static pixels agree up to noise + nearest-pixel rounding, except along occlusion edges
    assert np.median(es) < 0.01 and np.mean(es < 0.05) > 0.95
    assert np.median(np.concatenate(col_static)) < 12.0  # 8-bit levels (texture is smooth at the pixel scale)
    # the moving objects do not follow the camera motion
    assert len(ed) > 100 and np.mean(ed > 0.05) > 3 * np.mean(es > 0.05)


# ----------------------------------------------------------------------------- labels
def test_prior_covers_people_only_and_dynamic_covers_all(crowd_seq, crowd_world):
    names = [Path(n).name for _, n in read_list(crowd_seq / "rgb.txt")]
    seen = {KIND_PERSON: 0, KIND_BALLOON: 0, KIND_BOX: 0}
    for i, n in enumerate(names):
        _, kind, _, _ = _oracle_labels(crowd_world, i)
        sem = cv2.imread(str(crowd_seq / "semantic_mask" / n), cv2.IMREAD_UNCHANGED) > 0
        dyn = cv2.imread(str(crowd_seq / "dynamic_mask" / n), cv2.IMREAD_UNCHANGED) > 0
        assert np.array_equal(sem, kind == KIND_PERSON)  # the crowd preset's prior has no imperfections
        assert not (sem & ((kind == KIND_BALLOON) | (kind == KIND_BOX))).any()
        assert dyn[kind > 0].all() and not dyn[kind == 0].any()
        for k in seen:
            seen[k] += int((kind == k).sum())
    assert all(v > 0 for v in seen.values()), seen  # all three kinds are visible in the crowd sequence


def test_prior_imperfections(crowd_world):
    import copy

    from dgslam.data.synthetic.sensor import semantic_prior

    cfg = copy.deepcopy(crowd_world.cfg.prior)
    person = np.zeros((40, 40), bool)
    person[10:30, 15:25] = True
    rng = np.random.default_rng(0)
    cfg.dilate_px = 2
    assert (semantic_prior(person, cfg, rng) > 0).sum() > person.sum()
    cfg.dilate_px = -2
    er = semantic_prior(person, cfg, rng) > 0
    assert er.sum() < person.sum() and not (er & ~person).any()
    cfg.dilate_px, cfg.missed_frame_prob = 0, 1.0
    assert not semantic_prior(person, cfg, rng).any()


# ----------------------------------------------------------------------------- sensor and camera
def test_depth_noise_follows_the_kinect_model():
    cfg = load_preset("static", SMALL + ["num_frames=2", "sensor.random_dropout_prob=0", "sensor.edge_dropout_prob=0"])
    w = build_world(cfg)
    r = render_view(w, 0)
    noisy = frame_images(w, 0).depth / 5000.0
    ok = (noisy > 0) & (r.depth > 0)
    err = noisy[ok] - r.depth[ok]
    z = r.depth[ok]
    for lo, hi in ((1.0, 2.0), (2.0, 3.0), (3.0, 4.5)):
        sel = (z >= lo) & (z < hi)
        if sel.sum() < 300:
            continue
        expect = np.sqrt(np.mean(depth_sigma(z[sel], cfg.sensor) ** 2) + (1 / 5000.0) ** 2 / 12)
        assert np.std(err[sel]) == pytest.approx(expect, rel=0.15), (lo, hi)
        assert abs(np.mean(err[sel])) < 0.2 * expect
    q = np.round(noisy[ok] * 5000.0)
    np.testing.assert_allclose(q, noisy[ok] * 5000.0, atol=1e-6)  # 16-bit quantisation


def test_edge_dropouts_hit_depth_edges(crowd_world):
    from dgslam.data.synthetic.sensor import depth_edges

    sc = crowd_world.cfg.sensor
    r = render_view(crowd_world, 5)
    d = frame_images(crowd_world, 5).depth
    edges = depth_edges(r.depth, sc.edge_threshold)
    k = 2 * sc.edge_dropout_width + 1
    band = cv2.dilate(edges.astype(np.uint8), np.ones((k, k), np.uint8)) > 0
    inside = (r.depth >= 0.4) & (r.depth <= 6.0)
    assert edges.any() and (band & inside).sum() > 200
    assert np.mean(d[band & inside] == 0) == pytest.approx(sc.edge_dropout_prob, abs=0.08)
    assert np.mean(d[~band & inside] == 0) < 3 * sc.random_dropout_prob + 0.002


@pytest.mark.parametrize("preset", ["walking_static", "walking_xyz", "walking_rpy", "rpy_fast", "walking_rpy_fast"])
def test_camera_speed_matches_preset(preset):
    from dgslam.data.synthetic.trajectory import camera_trajectory

    cfg = load_preset(preset)
    times = np.arange(300) / 30.0
    T = camera_trajectory(cfg.camera, times, np.random.default_rng([0, 1]))
    v = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1).sum() / times[-1]
    assert v == pytest.approx(cfg.camera.trans_speed, rel=0.25)
    dR = np.einsum("nji,njk->nik", T[:-1, :3, :3], T[1:, :3, :3])
    ang = np.degrees(np.arccos(np.clip((np.trace(dR, axis1=1, axis2=2) - 1) / 2, -1, 1))).sum() / times[-1]
    assert ang == pytest.approx(cfg.camera.rot_speed, rel=0.35)  # follow_look_at is off in these presets


def test_every_preset_looks_into_the_room():
    for p in PRESETS:
        cfg = load_preset(p, ["sensor.width=64", "sensor.height=48"])
        w = build_world(cfg)
        for i in np.linspace(0, cfg.num_frames - 1, 4).astype(int):
            z = render_view(w, i).depth
            assert np.mean((z > 0.5) & (z < 5.0)) > 0.75, (p, i)


# ----------------------------------------------------------------------------- determinism and cache
@pytest.mark.parametrize("profile", ["ideal", "realistic"])
def test_same_seed_identical_bytes_different_seed_differs(tmp_path, profile):
    ov = [f"sensor.profile={profile}", "sensor.width=96", "sensor.height=72", "num_frames=4", "static_points_spacing=0.05"]
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    generate_sequence(load_preset("crowd", ov), a, progress=False)
    generate_sequence(load_preset("crowd", ov), b, progress=False)
    generate_sequence(load_preset("crowd", ov + ["seed=7"]), c, progress=False)
    ha, hb, hc = tree_hash(a), tree_hash(b), tree_hash(c)
    assert ha == hb
    own_times = profile == "realistic"  # depth frames are named by their own (seed-dependent, jittered) timestamps
    assert {k for k in ha if not (own_times and k.startswith("depth/"))} <= set(hc)
    diff = [k for k in ha if k.startswith(("rgb/", "depth/")) and ha[k] != hc.get(k)]
    assert len(diff) == 8  # every colour and depth image differs
    assert ha["groundtruth.txt"] != hc["groundtruth.txt"]


def test_ensure_sequence_caches_and_is_atomic(tmp_path):
    ov = ["sensor.width=64", "sensor.height=48", "static_points_spacing=0.08"]
    p1 = ensure_sequence("balloon", seed=1, num_frames=3, cache_dir=str(tmp_path), overrides=ov)
    assert (p1 / "manifest.json").is_file() and len(list((p1 / "rgb").iterdir())) == 3
    stamp = (p1 / "manifest.json").stat().st_mtime_ns
    p2 = ensure_sequence(str(PRESET_DIR / "balloon.yaml"), seed=1, num_frames=3, cache_dir=str(tmp_path), overrides=ov)
    assert p2 == p1 and (p1 / "manifest.json").stat().st_mtime_ns == stamp  # reused, not regenerated
    p3 = ensure_sequence("balloon", seed=2, num_frames=3, cache_dir=str(tmp_path), overrides=ov)
    assert p3 != p1 and "balloon" in p3.name
    assert not [p for p in (tmp_path / "synthetic").iterdir() if p.name.startswith(".")]  # no temp folders left
    # a folder without its manifest (e.g. copied half) is regenerated
    (p1 / "manifest.json").unlink()
    p4 = ensure_sequence("balloon", seed=1, num_frames=3, cache_dir=str(tmp_path), overrides=ov)
    assert p4 == p1 and (p1 / "manifest.json").is_file()


def test_generate_refuses_to_overwrite(tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "keep.txt").write_text("mine")
    with pytest.raises(FileExistsError):
        generate_sequence(load_preset("static", ["num_frames=1", "sensor.width=32", "sensor.height=24"]), tmp_path / "x", progress=False)
    assert (tmp_path / "x" / "keep.txt").read_text() == "mine"


# ----------------------------------------------------------------------------- the project's TUM loader
@pytest.mark.parametrize("preset", PRESETS)
def test_tum_loader_reads_every_preset(preset, tmp_path):
    data = pytest.importorskip("dgslam.data", reason="TUM loader not available")
    if not hasattr(data, "TUMSequence"):
        pytest.skip("dgslam.data.TUMSequence does not exist yet")
    out = tmp_path / preset
    generate_sequence(load_preset(preset, ["sensor.width=80", "sensor.height=60", "num_frames=3", "static_points_spacing=0.1"]), out, progress=False)
    seq = data.TUMSequence(out)
    assert len(seq) == 3
    intr = read_intrinsics(out)
    f = seq[1]
    assert f.rgb.shape == (60, 80, 3) and f.depth.shape == (60, 80)
    assert (f.intrinsics.fx, f.intrinsics.fy, f.intrinsics.cx, f.intrinsics.cy) == pytest.approx(intr[:4])
    name = read_list(out / "depth.txt")[1][1]
    np.testing.assert_allclose(f.depth, cv2.imread(str(out / name), cv2.IMREAD_UNCHANGED) / 5000.0, atol=1e-6)
    np.testing.assert_allclose(seq.ground_truth.poses, read_poses(out / "groundtruth.txt"), atol=1e-6)


# ----------------------------------------------------------------------------- presets and config
def test_presets_exist_and_load():
    need = {"static", "walking_xyz", "walking_static", "walking_halfsphere", "walking_rpy", "balloon", "moving_box", "crowd"}
    assert need <= set(PRESETS)
    for p in PRESETS:
        cfg = load_preset(p)
        assert cfg.name == p and 100 <= cfg.num_frames <= 300 and cfg.sensor.fps == 30.0
        assert (cfg.sensor.width, cfg.sensor.height) == (640, 480)
        people_only = p.startswith("walking_")
        if p == "static":
            assert not (cfg.people or cfg.balloons or cfg.boxes)
        if people_only:
            assert cfg.people and not cfg.balloons and not cfg.boxes
    assert load_preset("balloon").balloons and not load_preset("balloon").people
    assert load_preset("moving_box").boxes and not load_preset("moving_box").people
    crowd = load_preset("crowd")
    assert crowd.people and crowd.balloons and crowd.boxes


def test_unknown_preset_key_is_a_typed_error(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text("inherit_from: " + str(PRESET_DIR / "walking_xyz.yaml") + "\ncamera:\n  trans_sped: 0.3\n")
    with pytest.raises(ConfigError) as e:
        load_preset(str(f))
    assert "camera.trans_sped" in str(e.value) and str(f) in str(e.value)
    with pytest.raises(FileNotFoundError, match="known presets"):
        load_preset("no_such_preset")


def _preset_classes():
    return [c for c in vars(syncfg).values() if dataclasses.is_dataclass(c) and c.__module__ == syncfg.__name__]


def test_every_preset_key_documented_and_read():
    src = "\n".join(p.read_text() for p in (ROOT / "dgslam" / "data" / "synthetic").glob("*.py") if p.name != "config.py")
    for cls in _preset_classes():
        com = field_comments(cls)
        for f in dataclasses.fields(cls):
            assert com.get(f.name), f"{cls.__name__}.{f.name} has no comment"
            assert re.search(rf"\.{f.name}\b", src), f"{cls.__name__}.{f.name} is never read"


def test_texture_fast_path_matches_reference():
    tex = SolidTexture(3)
    rng = np.random.default_rng(1)
    p = rng.uniform(-60, 60, (5000, 3)).astype(np.float32)
    f = rng.uniform(0.5, 2, 5000).astype(np.float32)
    np.testing.assert_allclose(tex.octaves(p, f), tex.octaves(p, f, reference=True), atol=1e-5)


def test_people_walk_swing_limbs_sit_and_stand():
    from dgslam.data.synthetic.actors import Person
    from dgslam.data.synthetic.config import PersonConfig
    from dgslam.data.synthetic.materials import MaterialTable

    cfg = PersonConfig(waypoints=[[1.0, 1.0], [3.0, 1.0], [3.0, 3.0]], speed=1.0, sit_at=1, sit_yaw=90.0, sit_duration=1.0, loop=False)
    p = Person(cfg, MaterialTable(np.random.default_rng(0)), 20.0, np.random.default_rng(0))

    def pelvis(t):
        return p.parts(t)[0].pose[:3, 3]

    def feet(t):
        return [q.pose[:3, 3] for q in p.parts(t) if q.mesh is p.meshes["foot"]]

    # walking along +x: the pelvis advances at the set speed, the feet alternate
    assert pelvis(1.0)[0] - pelvis(0.5)[0] == pytest.approx(0.5, abs=0.05)
    f1, f2 = feet(0.6), feet(0.95)
    assert np.sign(f1[0][0] - f1[1][0]) != np.sign(f2[0][0] - f2[1][0])
    # at the chair: turned to face +y, sitting lowers the pelvis by about a thigh length, then standing up restores it
    standing = pelvis(0.2)[2]
    times = np.arange(2.0, 8.0, 0.05)
    heights = np.array([pelvis(t)[2] for t in times])
    assert heights.min() < standing - 0.3 and heights[-1] == pytest.approx(standing, abs=0.05)
    seated_t = times[heights.argmin()]
    yaw = np.arctan2(p.parts(seated_t)[0].pose[1, 0], p.parts(seated_t)[0].pose[0, 0])
    assert np.degrees(yaw) == pytest.approx(90.0, abs=5)
    assert p.chair() is not None


@pytest.mark.parametrize(
    "override, key",
    [("camera.center=[1,2]", "camera.center"), ("sensor.depth_min=7.0", "sensor.depth_min"), ("sensor.fps=0", "sensor.fps")],
)
def test_bad_preset_values_name_the_key(override, key):
    with pytest.raises(ConfigError) as e:
        load_preset("walking_xyz", [override])
    assert key in str(e.value) and "walking_xyz.yaml" in str(e.value)


def test_preset_relative_path_from_elsewhere(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert load_preset("configs/synthetic/balloon.yaml").name == "balloon"


def test_room_looks_the_same_in_every_preset():
    """Static surfaces away from chairs get the same colour whatever moves in the preset (and whatever the seed)."""
    worlds = [build_world(load_preset(p, ["sensor.width=64", "sensor.height=48", f"seed={s}"])) for p, s in (("static", 0), ("crowd", 3), ("balloon", 5))]
    rng = np.random.default_rng(0)
    pts = np.stack([rng.uniform(0.5, 5.5, 400), np.full(400, 5.0), rng.uniform(2.4, 2.9, 400)], 1).astype(np.float32)  # back wall, above the shelf
    cols = []
    for w in worlds:
        mat = w.static.material[w.static.obj == w.static.names.index("wall_y1")][0]
        cols.append(w.renderer.texture.albedo(pts, np.full(400, mat), w.renderer.materials))
    np.testing.assert_array_equal(cols[0], cols[1])
    np.testing.assert_array_equal(cols[0], cols[2])
