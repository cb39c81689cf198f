"""Shared by the front-end tests (test_frontend, test_frontend_state): three planes seen by a small moving camera,
its frames (depth ray-cast, optionally textured colour), and an oracle update operator (true correspondences)."""
from __future__ import annotations

from typing import Optional

import numpy as np
import torch

from dgslam.data.frame import Frame
from dgslam.frontend.config import FrontendConfig
from dgslam.frontend.operators import FlowRevision
from dgslam.geometry import se3
from dgslam.geometry.camera import Intrinsics
from dgslam.geometry.projective import cell_grid, reproject

W, H = 96, 64
INTR = Intrinsics(fx=80.0, fy=80.0, cx=47.5, cy=31.5, width=W, height=H)
# the scene: three planes n . x = c (world), seen from cameras near the origin looking along +z
PLANES = [(np.array([0.0, 0.0, 1.0]), 3.0), (np.array([0.0, -1.0, 0.0]), 0.8), (np.array([1.0, 0.0, 0.3]), 1.4)]


def depth_of(T_wc: np.ndarray, intr: Intrinsics, h: int, w: int) -> np.ndarray:
    """Ray-cast depth (camera z, metres) of the planes for pixel centres of an h x w image."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    rays = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], -1)  # z = 1
    R, t = T_wc[:3, :3], T_wc[:3, 3]
    best = np.full((h, w), np.inf)
    for n, c in PLANES:
        nr = rays @ (R.T @ n)
        s = (c - n @ t) / np.where(np.abs(nr) < 1e-9, 1e-9, nr)
        best = np.where((s > 0.05) & (s < best), s, best)
    return np.where(np.isfinite(best), best, 0.0)


def trajectory(n: int) -> list[np.ndarray]:
    """``n`` camera-to-world poses [4, 4] of a small smooth motion."""
    out = []
    for k in range(n):
        xi = torch.tensor([0.012 * k, 0.004 * np.sin(k), 0.006 * k, 0.01 * np.sin(0.5 * k), 0.004 * k, 0.0], dtype=torch.float64)
        out.append(se3.se3_exp(xi).numpy())
    return out


def _texture(T_wc: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """[H, W, 3] colour of the world points the pixels see: smooth stripes and fine detail (for real optical flow)."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = np.stack([(u - INTR.cx) / INTR.fx, (v - INTR.cy) / INTR.fy, np.ones_like(u)], -1)
    X = (rays * depth[..., None]) @ T_wc[:3, :3].T + T_wc[:3, 3]
    g = 0.5 + 0.25 * np.sin(9 * X[..., 0] + 4 * X[..., 2]) * np.cos(7 * X[..., 1] + 3 * X[..., 0])
    g = g + 0.15 * np.sin(31 * (X[..., 0] + X[..., 1] + 0.5 * X[..., 2]))
    return np.repeat(np.clip(g, 0.0, 1.0)[..., None], 3, -1)


def frames_of(poses, textured: bool = False) -> list[Frame]:
    """The frames of ``poses``: ray-cast depth, colour black (the oracle needs none) or ``textured``."""
    frames = []
    for k, T in enumerate(poses):
        d = depth_of(T, INTR, H, W)
        rgb = _texture(T, d) if textured else np.zeros((H, W, 3))
        frames.append(Frame(index=k, timestamp=float(k), rgb=rgb.astype(np.float32), depth=d.astype(np.float32),
                            intrinsics=INTR))
    return frames


class OracleUpdate:
    """Targets = correspondences induced by the TRUE poses and depths; optional garbage in a box."""

    def __init__(self, poses_wc, corrupt_box: Optional[tuple] = None):
        self.poses_wc = {k: torch.as_tensor(T) for k, T in enumerate(poses_wc)}
        self.gintr = INTR.scaled(W // 8, H // 8)
        self.frames: set[int] = set()
        self.corrupt_box = corrupt_box
        self.calls = 0

    def add_frame(self, idx, image, depth):
        self.frames.add(idx)

    def remove_frame(self, idx):
        self.frames.discard(idx)

    def drop_edges(self, ii, jj):
        pass

    def retire_edges(self, ii, jj):
        pass

    def has_pair(self, a, b):
        return False  # stateless: every edge new to the graph costs new work

    def state_dict(self):
        return {"frames": sorted(self.frames)}

    def load_state_dict(self, state):
        self.frames = set(state["frames"])

    def _true(self, ii, jj):
        fr = sorted(set(ii.tolist()) | set(jj.tolist()))
        pos = {f: k for k, f in enumerate(fr)}
        G = torch.stack([se3.inverse(self.poses_wc[f]) for f in fr])
        disp = torch.stack([torch.as_tensor(1 / depth_of(self.poses_wc[f].numpy(), self.gintr, H // 8, W // 8)) for f in fr])
        li = torch.tensor([pos[f] for f in ii.tolist()])
        lj = torch.tensor([pos[f] for f in jj.tolist()])
        return reproject(G, disp, self.gintr, li, lj)

    def update(self, ii, jj, coords, valid):
        assert all(int(f) in self.frames for f in torch.cat([ii, jj]))
        self.calls += 1
        rep = self._true(ii, jj)
        target = rep.coords.float()
        weight = rep.valid[..., None].float().expand(*rep.valid.shape, 2).clone()
        if self.corrupt_box is not None:
            y0, y1, x0, x1 = self.corrupt_box
            target[:, y0:y1, x0:x1] += 7.0
        return FlowRevision(target=target, weight=weight)

    def mean_flow(self, a, b, weight=None):
        rep = self._true(torch.tensor([a]), torch.tensor([b]))
        g = cell_grid(H // 8, W // 8, torch.float64)
        mag = (rep.coords[0] - g).norm(dim=-1)
        if weight is None:
            return float(mag.mean() * 8)
        return float((mag * weight).sum() / weight.sum() * 8)


def small_cfg(**kw) -> FrontendConfig:
    """A front end for the small scene (a short window; every rule of the default config)."""
    cfg = FrontendConfig(filter_thresh=3.0, keyframe_thresh=0.3, frontend_window=6, max_factors=20, iters1=3, iters2=1)
    for k, v in kw.items():
        setattr(cfg, k, v)
    return cfg


def track(fe, frame, static=None, keyframe_static=None, undoable=False):
    """``fe.track`` and, for a new keyframe, ``complete_keyframe`` with ``keyframe_static`` (None: the frame's mask)."""
    r = fe.track(frame, static, undoable=undoable)
    if r.needs_mask:
        r = fe.complete_keyframe(frame.index, keyframe_static)
    return r
