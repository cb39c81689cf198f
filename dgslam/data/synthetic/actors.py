"""Moving things: articulated walking people, a drifting balloon, a pushed or carried box.

Every actor gives, at time ``t``, a list of :class:`Part`: a rest-pose mesh, its 4 x 4 pose in the
world and a material. The rest-pose vertices (plus a per-part offset) are the texture
coordinates, so the texture moves with the part.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dgslam.data.synthetic.config import BalloonConfig, BoxConfig, PersonConfig
from dgslam.data.synthetic.materials import MaterialTable
from dgslam.data.synthetic.mesh import Mesh, box, cylinder, ellipsoid
from dgslam.data.synthetic.scene import Chair
from dgslam.data.synthetic.texture import PATTERN_POSTER, PATTERN_STRIPES
from dgslam.data.synthetic.trajectory import WanderPath, rot_axis

KIND_STATIC, KIND_PERSON, KIND_BALLOON, KIND_BOX = 0, 1, 2, 3
KIND_NAMES = {KIND_STATIC: "static", KIND_PERSON: "person", KIND_BALLOON: "balloon", KIND_BOX: "box"}


@dataclass
class Part:
    mesh: Mesh  # rest-pose mesh, part frame
    pose: np.ndarray  # [4, 4] part frame -> world
    material: int  # material id
    tex_offset: np.ndarray  # [3] metres added to rest-pose coordinates for texturing


def _T(R=None, t=(0.0, 0.0, 0.0)) -> np.ndarray:
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    T[:3, 3] = t
    return T


def _pitch(theta: float) -> np.ndarray:
    """Rotation about the local y axis that swings a hanging limb (-z) forward (+x) by ``theta`` radians."""
    return rot_axis(1, -theta)


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


class _Script:
    """Piecewise timeline of a floor actor: stand / walk / turn / sit phases (times in seconds)."""

    def __init__(self):
        self.phases: list[tuple] = []  # (t0, t1, kind, data)

    def add(self, dur, kind, **data):
        t0 = self.phases[-1][1] if self.phases else -1e9
        self.phases.append((t0, t0 + dur, kind, data))

    def at(self, t: float):
        for t0, t1, kind, data in self.phases:
            if t < t1:
                return t0, t1, kind, data
        return self.phases[-1]


def _heading(d):
    return float(np.arctan2(d[1], d[0]))


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def _floor_script(waypoints, speed, start, loop, duration, sit_at=-1, sit_yaw=0.0, sit_duration=0.0, turn_rate=np.pi) -> _Script:
    """Timeline that walks the waypoints (ping-pong if ``loop``), turning in place at sharp corners."""
    wp = [np.asarray(w, float) for w in waypoints]
    sc = _Script()
    yaw = _heading(wp[1] - wp[0]) if len(wp) > 1 else 0.0
    sc.phases.append((-1e9, start, "stand", {"pos": wp[0], "yaw": yaw}))
    path_length = sum(float(np.linalg.norm(b - a)) for a, b in zip(wp[:-1], wp[1:]))
    if len(wp) < 2 or speed <= 0 or path_length < 1e-6:
        sc.phases[-1] = (-1e9, 1e9, "stand", {"pos": wp[0], "yaw": yaw})
        return sc
    order = list(range(len(wp)))
    idx, k = 0, 0
    while sc.phases[-1][1] < duration + 1.0:
        i, j = order[idx], None
        if idx + 1 < len(order):
            j = order[idx + 1]
        elif loop:
            order = order[::-1]
            idx = 0
            continue
        else:
            sc.add(1e9, "stand", pos=wp[i], yaw=yaw)
            break
        if i == sit_at and sit_at >= 0 and k > 0:
            ty = np.deg2rad(sit_yaw)
            dt = abs(_wrap(ty - yaw)) / turn_rate
            sc.add(max(dt, 0.3), "turn", pos=wp[i], yaw0=yaw, yaw1=yaw + _wrap(ty - yaw))
            yaw = ty
            sc.add(1.2, "sit", pos=wp[i], yaw=yaw, s0=0.0, s1=1.0)
            sc.add(sit_duration, "sit", pos=wp[i], yaw=yaw, s0=1.0, s1=1.0)
            sc.add(1.2, "sit", pos=wp[i], yaw=yaw, s0=1.0, s1=0.0)
        new_yaw = _heading(wp[j] - wp[i])
        turn = _wrap(new_yaw - yaw)
        if abs(turn) > np.deg2rad(30):
            sc.add(abs(turn) / turn_rate, "turn", pos=wp[i], yaw0=yaw, yaw1=yaw + turn)
        yaw = new_yaw
        length = float(np.linalg.norm(wp[j] - wp[i]))
        sc.add(length / speed, "walk", p0=wp[i], p1=wp[j], yaw=yaw)
        idx += 1
        k += 1
    return sc


def _script_state(sc: _Script, t: float):
    """-> (position [2], yaw, walking (0/1), sit level (0..1), distance walked up to t)."""
    dist = 0.0
    for t0, t1, kind, d in sc.phases:
        if kind == "walk":
            L = float(np.linalg.norm(d["p1"] - d["p0"]))
            if t >= t1:
                dist += L
                continue
        if t < t1 or (t0, t1) == sc.phases[-1][:2]:
            if kind == "stand":
                return d["pos"], d["yaw"], 0.0, 0.0, dist
            if kind == "turn":
                a = _smoothstep((t - t0) / max(t1 - t0, 1e-6))
                return d["pos"], d["yaw0"] + a * (d["yaw1"] - d["yaw0"]), 0.0, 0.0, dist
            if kind == "sit":
                a = _smoothstep((t - t0) / max(t1 - t0, 1e-6))
                return d["pos"], d["yaw"], 0.0, d["s0"] + a * (d["s1"] - d["s0"]), dist
            a = np.clip((t - t0) / max(t1 - t0, 1e-6), 0, 1)
            L = float(np.linalg.norm(d["p1"] - d["p0"]))
            return d["p0"] + a * (d["p1"] - d["p0"]), d["yaw"], 1.0, 0.0, dist + a * L
    d = sc.phases[-1][3]
    return d.get("pos", np.zeros(2)), d.get("yaw", 0.0), 0.0, 0.0, dist


class Person:
    """An articulated walker (torso, head, upper/lower arms and legs, feet) following a floor script."""

    REF = 1.75  # metres; body height the limb lengths below are given for

    def __init__(self, cfg: PersonConfig, mats: MaterialTable, duration: float, rng: np.random.Generator):
        if len(cfg.waypoints) < 1 or any(len(w) != 2 for w in cfg.waypoints):
            raise ValueError(f"person waypoints must be a list of [x, y] pairs, got {cfg.waypoints!r}")
        if cfg.sit_at >= len(cfg.waypoints):
            raise ValueError(f"person sit_at={cfg.sit_at} is not a waypoint index (there are {len(cfg.waypoints)})")
        self.cfg = cfg
        s = cfg.height / self.REF
        self.s = s
        self.thigh, self.shin, self.foot_h = 0.43 * s, 0.43 * s, 0.07 * s
        self.upper_arm, self.forearm = 0.3 * s, 0.27 * s
        self.stride = 0.8 * cfg.height  # metres per gait cycle (two steps)
        look = np.random.default_rng([cfg.look, 31])
        skin = mats.add(np.array([0.85, 0.65, 0.5]) * look.uniform(0.55, 1.05), contrast=0.15, freq=2.0, jitter=0.02)
        shirt = mats.add(look.uniform(0.1, 0.9, 3), look.uniform(0.1, 0.9, 3), contrast=0.3, freq=1.6, pattern=[0, PATTERN_STRIPES, PATTERN_POSTER][cfg.look % 3])
        trousers = mats.add(look.uniform(0.05, 0.5, 3), contrast=0.3, freq=2.0)
        shoes = mats.add(look.uniform(0.05, 0.3, 3), contrast=0.3)
        hair = mats.add(look.uniform(0.05, 0.45, 3), contrast=0.4, freq=3.0)
        self.mat = dict(skin=skin, shirt=shirt, trousers=trousers, shoes=shoes, hair=hair)
        self.tex_off = rng.uniform(-50, 50, 3)
        self.meshes = {
            "pelvis": cylinder(0.12 * s, 0.18 * s, -0.08 * s, 0.06 * s, 14),
            "torso": cylinder(0.12 * s, 0.2 * s, 0.0, 0.5 * s, 14),
            "neck": cylinder(0.05 * s, 0.05 * s, 0.0, 0.1 * s, 8),
            "head": ellipsoid(0.1 * s, 0.085 * s, 0.12 * s),
            "hair": ellipsoid(0.105 * s, 0.09 * s, 0.07 * s),
            "thigh": cylinder(0.075 * s, 0.075 * s, -self.thigh, 0.0, 10),
            "shin": cylinder(0.055 * s, 0.055 * s, -self.shin, 0.0, 10),
            "foot": box([-0.05 * s, -0.05 * s, -self.foot_h], [0.2 * s, 0.05 * s, 0.0]),
            "upper_arm": cylinder(0.045 * s, 0.045 * s, -self.upper_arm, 0.0, 8),
            "forearm": cylinder(0.04 * s, 0.04 * s, -self.forearm, 0.0, 8),
            "hand": ellipsoid(0.035 * s, 0.025 * s, 0.06 * s, 8, 6),
        }
        self.script = _floor_script(cfg.waypoints, cfg.speed, cfg.start, cfg.loop, duration, cfg.sit_at, cfg.sit_yaw, cfg.sit_duration)

    def chair(self) -> Chair | None:
        """The chair this person sits on (static scene), or None."""
        if self.cfg.sit_at < 0:
            return None
        x, y = self.cfg.waypoints[self.cfg.sit_at]
        yaw = np.deg2rad(self.cfg.sit_yaw)
        back = -self.thigh + 0.1 * self.s
        return Chair(x + back * np.cos(yaw), y + back * np.sin(yaw), yaw, self.shin + self.foot_h - 0.075 * self.s)

    def state(self, t: float):
        """Smoothed (position [2], yaw, gait amplitude, sit level, walked distance) at time ``t``."""
        pos, _, _, sit, dist = _script_state(self.script, t)
        ys, ws = [], []
        for dt in np.linspace(-0.25, 0.25, 7):
            _, y, w, _, _ = _script_state(self.script, t + dt)
            ys.append(y)
            ws.append(w)
        ys = np.unwrap(np.array(ys))
        return np.asarray(pos, float), float(ys.mean()), float(np.mean(ws)), float(sit), float(dist)

    def parts(self, t: float) -> list[Part]:
        pos, yaw, amp, sit, dist = self.state(t)
        phi = 2 * np.pi * dist / self.stride
        s = self.s
        # legs: hip flexion (forward swing) and knee flexion, radians
        legs = []
        for side, ph in ((1, phi), (-1, phi + np.pi)):
            hip = amp * np.deg2rad(25) * np.sin(ph) + sit * np.pi / 2
            knee = amp * np.deg2rad(5 + 40 * max(0.0, np.cos(ph))) + sit * np.pi / 2
            legs.append((side, hip, hip - knee))
        ext = [self.thigh * np.cos(h) + self.shin * np.cos(sh) for _, h, sh in legs]
        hip_z = max(ext) + self.foot_h
        hip_x = -sit * self.thigh
        pelvis = np.array([hip_x, 0.0, hip_z])
        lean = np.deg2rad(12) * np.sin(np.pi * sit) + np.deg2rad(4) * amp
        R_torso = rot_axis(1, lean)  # forward lean
        T_body = _T(rot_axis(2, yaw), (pos[0], pos[1], 0.0))
        out = []

        def put(name, T_local, mat):
            out.append(Part(self.meshes[name], T_body @ T_local, self.mat[mat], self.tex_off + 3.0 * len(out)))

        put("pelvis", _T(None, pelvis), "trousers")
        T_torso = _T(R_torso, pelvis + [0, 0, 0.04 * s])
        put("torso", T_torso, "shirt")
        T_neck = T_torso @ _T(None, (0, 0, 0.5 * s))
        put("neck", T_neck, "skin")
        put("head", T_neck @ _T(None, (0, 0, 0.17 * s)), "skin")
        put("hair", T_neck @ _T(None, (-0.01 * s, 0, 0.23 * s)), "hair")
        for side, hip, shin_abs in legs:
            T_hip = _T(None, pelvis + [0, side * 0.1 * s, 0]) @ _T(_pitch(hip))
            put("thigh", T_hip, "trousers")
            T_knee = T_hip @ _T(None, (0, 0, -self.thigh)) @ _T(_pitch(shin_abs - hip))
            put("shin", T_knee, "trousers")
            T_ankle = T_knee @ _T(None, (0, 0, -self.shin)) @ _T(_pitch(-shin_abs))
            put("foot", T_ankle, "shoes")
        for side, ph in ((1, phi + np.pi), (-1, phi)):
            sh = amp * np.deg2rad(22) * np.sin(ph) + sit * np.deg2rad(25)
            el = np.deg2rad(12) + amp * np.deg2rad(10) * (1 + np.sin(ph)) + sit * np.deg2rad(50)
            T_sh = T_torso @ _T(None, (0, side * 0.25 * s, 0.46 * s)) @ _T(_pitch(sh) @ rot_axis(0, side * np.deg2rad(6)))
            put("upper_arm", T_sh, "shirt")
            T_el = T_sh @ _T(None, (0, 0, -self.upper_arm)) @ _T(_pitch(el))
            put("forearm", T_el, "skin")
            put("hand", T_el @ _T(None, (0, 0, -self.forearm - 0.05 * s)), "skin")
        return out


class Balloon:
    """A balloon drifting on an erratic smooth path, slowly spinning."""

    def __init__(self, cfg: BalloonConfig, mats: MaterialTable, duration: float, rng: np.random.Generator):
        self.cfg = cfg
        self.path = WanderPath(rng, cfg.amplitude, cfg.speed, cfg.speed_variation, cfg.components, duration)
        self.spin = rng.uniform(-0.8, 0.8)
        r = cfg.radius
        self.mesh = ellipsoid(r, r, 1.15 * r, 40, 24)
        self.mat = mats.add(rng.uniform(0.2, 1.0, 3), rng.uniform(0.2, 1.0, 3), contrast=0.25, freq=2.0, pattern=PATTERN_POSTER)
        self.tex_off = rng.uniform(-50, 50, 3)

    def parts(self, t: float) -> list[Part]:
        p = np.asarray(self.cfg.center, float) + self.path(np.array([t]))[0]
        return [Part(self.mesh, _T(rot_axis(2, self.spin * t), p), self.mat, self.tex_off)]


class MovingBox:
    """A box pushed along the floor (or carried at ``lift``) through waypoints, with a slight wobble."""

    def __init__(self, cfg: BoxConfig, mats: MaterialTable, duration: float, rng: np.random.Generator):
        if len(cfg.size) != 3:
            raise ValueError(f"box size must be [sx, sy, sz] metres, got {cfg.size!r}")
        self.cfg = cfg
        sx, sy, sz = cfg.size
        self.mesh = box([-sx / 2, -sy / 2, 0.0], [sx / 2, sy / 2, sz])
        self.mat = mats.add([0.7, 0.52, 0.3], contrast=0.45, freq=1.4)
        self.tex_off = rng.uniform(-50, 50, 3)
        self.wobble = rng.uniform(0, 2 * np.pi)
        self.script = _floor_script(cfg.waypoints, cfg.speed, cfg.start, cfg.loop, duration, turn_rate=np.pi / 2)

    def parts(self, t: float) -> list[Part]:
        pos, yaw, moving, _, _ = _script_state(self.script, t)
        yaw = yaw + moving * 0.05 * np.sin(2.3 * t + self.wobble)
        z = self.cfg.lift + (0.02 * moving * abs(np.sin(3.0 * t)) if self.cfg.lift > 0 else 0.0)
        return [Part(self.mesh, _T(rot_axis(2, yaw), (pos[0], pos[1], z)), self.mat, self.tex_off)]
