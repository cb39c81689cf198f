"""Smooth random wander paths with a set speed, and the hand-held camera built from them."""
from __future__ import annotations

import numpy as np

from dgslam.data.synthetic.config import CameraPathConfig


class WanderPath:
    """A bounded smooth random curve ``c(t) [D]`` travelled at a set mean speed.

    The curve is ``amplitude * sum_k w_k sin(2 pi f_k s + phi_k)`` per axis (``sum |w_k| = 1``, so it
    stays within ``+-amplitude``), re-parametrised by arc length so that its speed is
    ``speed * m(t)`` with a smooth modulation ``m(t) = 1 + variation * (...)`` (units of speed: per second).
    """

    def __init__(self, rng: np.random.Generator, amplitude, speed: float, variation: float, components: int, duration: float, ds: float = 1e-3):
        self.amp = np.asarray(amplitude, float)
        D = len(self.amp)
        K = max(1, components)
        self.freq = rng.uniform(0.2, 1.0, (D, K))
        self.phase = rng.uniform(0, 2 * np.pi, (D, K))
        w = rng.uniform(0.5, 1.0, (D, K)) / self.freq
        self.w = w / w.sum(1, keepdims=True)
        self.speed, self.var = float(speed), float(variation)
        self.mod_f = rng.uniform(0.1, 0.4, 2)
        self.mod_p = rng.uniform(0, 2 * np.pi, 2)
        need = self.arclength(np.array([duration + 1.0]))[0]
        S, s, ell = 1.0, None, None
        while True:
            s = np.arange(0.0, S + ds, ds)
            c = self.curve(s)
            seg = np.linalg.norm(np.diff(c, axis=0), axis=1)
            ell = np.concatenate([[0.0], np.cumsum(seg)])
            if ell[-1] >= need or S > 1e4 or not np.any(self.amp):
                break
            S *= 2
        self.s_grid, self.ell_grid = s, ell

    def curve(self, s: np.ndarray) -> np.ndarray:
        """Curve at parameters ``s [N]`` -> ``[N, D]``."""
        arg = 2 * np.pi * self.freq[None] * s[:, None, None] + self.phase[None]
        return self.amp * (self.w[None] * np.sin(arg)).sum(-1)

    def arclength(self, t: np.ndarray) -> np.ndarray:
        """Distance travelled by time ``t`` (integral of the modulated speed)."""
        f, p = self.mod_f, self.mod_p
        integ = 0.6 * (np.cos(p[0]) - np.cos(2 * np.pi * f[0] * t + p[0])) / (2 * np.pi * f[0])
        integ += 0.4 * (np.cos(p[1]) - np.cos(2 * np.pi * f[1] * t + p[1])) / (2 * np.pi * f[1])
        return self.speed * (t + self.var * integ)

    def __call__(self, t) -> np.ndarray:
        """Position on the curve at times ``t [N]`` seconds -> ``[N, D]``."""
        t = np.atleast_1d(np.asarray(t, float))
        ell = self.arclength(t)
        s = np.interp(ell, self.ell_grid, self.s_grid)
        if (ell < 0).any():  # just before t = 0 (the first frame's exposure): extend the curve linearly in s
            slope = (self.ell_grid[1] - self.ell_grid[0]) / max(self.s_grid[1] - self.s_grid[0], 1e-12)
            s = np.where(ell < 0, ell / max(slope, 1e-12), s)
        return self.curve(s)


def look_rotation(eye: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Camera-to-world rotation ``[3, 3]`` of a camera at ``eye`` looking at ``target`` (OpenCV axes: x right, y down, z forward)."""
    f = np.asarray(target, float) - eye
    f /= np.linalg.norm(f)
    r = np.cross(f, up)
    if np.linalg.norm(r) < 1e-6:
        r = np.cross(f, (0.0, 1.0, 0.0))
    r /= np.linalg.norm(r)
    d = np.cross(f, r)
    return np.stack([r, d, f], 1)


def rot_axis(axis: int, angle: float) -> np.ndarray:
    """Rotation ``[3, 3]`` by ``angle`` radians about coordinate axis 0/1/2."""
    c, s = np.cos(angle), np.sin(angle)
    R = np.eye(3)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


class CameraPath:
    """The hand-held camera of ``cfg`` as a continuous function of time (seconds after the first frame).

    Built once per sequence (the random wander paths are drawn from ``rng`` here), then evaluated at any
    times: the frame timestamps, and the sub-frame, row and depth-frame times of the realistic sensor.
    ``duration`` only sets how far ahead the arc-length tables reach (one second more is always kept).
    """

    def __init__(self, cfg: CameraPathConfig, duration: float, rng: np.random.Generator):
        self.cfg = cfg
        self.pos_path = WanderPath(rng, cfg.trans_amplitude, cfg.trans_speed, cfg.speed_variation, cfg.components, duration)
        self.rot_path = WanderPath(rng, cfg.rot_amplitude, cfg.rot_speed, cfg.speed_variation, cfg.components, duration)
        self.center = np.asarray(cfg.center, float)
        self.look_at = np.asarray(cfg.look_at, float)
        self.R_fixed = look_rotation(self.center, self.look_at)

    def __call__(self, t) -> np.ndarray:
        """Camera-to-world poses ``[N, 4, 4]`` at times ``t [N]`` (seconds after the first frame)."""
        t = np.atleast_1d(np.asarray(t, float))
        pos = self.center + self.pos_path(t)
        ang = np.deg2rad(self.rot_path(t))
        poses = np.tile(np.eye(4), (len(t), 1, 1))
        for i in range(len(t)):
            R0 = look_rotation(pos[i], self.look_at) if self.cfg.follow_look_at else self.R_fixed
            yaw, pitch, roll = ang[i]
            poses[i, :3, :3] = R0 @ rot_axis(1, yaw) @ rot_axis(0, pitch) @ rot_axis(2, roll)
            poses[i, :3, 3] = pos[i]
        return poses

    def batch(self, t) -> np.ndarray:
        """The poses of :meth:`__call__` computed for all times at once (agree to ~1e-15; for the many row and
        sub-frame instants of a rolling-shutter frame, where the per-time loop would dominate)."""
        t = np.atleast_1d(np.asarray(t, float))
        pos = self.center + self.pos_path(t)
        ang = np.deg2rad(self.rot_path(t))
        R0 = look_rotation_batch(pos, self.look_at) if self.cfg.follow_look_at else np.broadcast_to(self.R_fixed, (len(t), 3, 3))
        R = R0 @ rot_axis_batch(1, ang[:, 0]) @ rot_axis_batch(0, ang[:, 1]) @ rot_axis_batch(2, ang[:, 2])
        poses = np.tile(np.eye(4), (len(t), 1, 1))
        poses[:, :3, :3] = R
        poses[:, :3, 3] = pos
        return poses


def rot_axis_batch(axis: int, angle: np.ndarray) -> np.ndarray:
    """Rotations ``[N, 3, 3]`` by ``angle [N]`` radians about coordinate axis 0/1/2 (as :func:`rot_axis`)."""
    c, s = np.cos(angle), np.sin(angle)
    R = np.tile(np.eye(3), (len(angle), 1, 1))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R[:, i, i], R[:, i, j], R[:, j, i], R[:, j, j] = c, -s, s, c
    return R


def look_rotation_batch(eye: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Camera-to-world rotations ``[N, 3, 3]`` of cameras at ``eye [N, 3]`` looking at ``target [3]`` (as :func:`look_rotation`)."""
    f = np.asarray(target, float)[None] - eye
    f = f / np.linalg.norm(f, axis=1, keepdims=True)
    r = np.cross(f, np.asarray(up, float)[None])
    flat = np.linalg.norm(r, axis=1) < 1e-6
    if flat.any():
        r[flat] = np.cross(f[flat], np.array([0.0, 1.0, 0.0])[None])
    r = r / np.linalg.norm(r, axis=1, keepdims=True)
    d = np.cross(f, r)
    return np.stack([r, d, f], 2)


def camera_trajectory(cfg: CameraPathConfig, times: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Camera-to-world poses ``[N, 4, 4]`` at ``times [N]`` seconds for the hand-held path ``cfg``."""
    duration = float(times[-1] - times[0]) if len(times) else 0.0
    return CameraPath(cfg, duration, rng)(times - times[0])
