"""Tracking loss: telling a frame the system cannot place, and finding the camera again (``recovery``).

Three checks, each with its thresholds in :class:`RecoveryConfig` (configs/base.yaml):

1. **usable frame** (:func:`frame_usable`): enough valid depth and enough image contrast. A black frame, a blackout,
   a lens covered by a hand or a dead depth sensor fail here and never reach the trackers.
2. **geometric consistency** (:func:`depth_consistency`) of a tracked pose against a keyframe whose pose is trusted:
   the frame's static depth, moved by the two poses into the keyframe, must land inside it (``min_overlap``) and
   agree with the keyframe's own depth (``min_consistent``). A pose the front end got wrong after a gap or a fast
   turn puts the frame's surfaces in front of or behind the keyframe's. A tracked frame whose overlap is small
   (the camera has moved far from the last keyframe) but at least ``min_overlap_agreeing``, with an agreement of at
   least ``confirm_consistent``, passes: so little shared surface agreeing so well is evidence of a right pose, not
   of a lost one (a fast turn in the crowd preset, frame 521: overlap 12 %, agreement 94 %, NCC 0.99, had been
   declared lost).
3. **fine tracking's reliable fraction** (keyframes): fewer static, opaque, depth-consistent pixels against the map's
   render than ``min_fine_reliable`` means the map does not explain the frame at that pose.

While lost, every usable frame is matched against the mapped keyframes (:class:`Relocaliser`): the ``candidates``
keyframes whose thumbnails look most like it, DIS optical flow from each to the frame, the flow's correspondences
lifted to 3-D by both depths, a RANSAC rigid fit (``ransac_*``), the best fit confirmed by the consistency check
and refined by fine tracking against the map's render. The loop (dgslam.slam.system) then restarts the front
end from that pose; the frames in between get no pose.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import cv2
import numpy as np
import torch

from dgslam.geometry.camera import Intrinsics

Tensor = torch.Tensor


@dataclass
class RecoveryConfig:
    enabled: bool = True  # detect tracking loss, pause tracking and mapping while lost, relocalise against mapped keyframes; false = track every frame
    min_valid_depth: float = 0.2  # a frame is usable only when at least this fraction of its pixels has valid depth
    min_image_std: float = 0.03  # ... and the standard deviation of its grey levels ([0, 1]) is at least this (black, covered, blacked-out frames fall below)
    check_stride: int = 4  # pixels between the samples of the consistency check (working resolution)
    depth_tolerance: float = 0.05  # a sample agrees with the keyframe when its depth there is within this fraction of the keyframe's depth ...
    depth_tolerance_min: float = 0.03  # ... or within this many metres, whichever is larger
    min_overlap: float = 0.15  # lost when fewer than this fraction of the frame's static depth samples land inside the reference keyframe on valid static depth
    min_consistent: float = 0.4  # lost when fewer than this fraction of the samples landing on the last keyframe agree with its depth (calibration: BENCHMARKS.md)
    min_photometric: float = 0.5  # ... or when those samples' grey levels correlate (NCC) less than this with the keyframe's at the same points; -1 = not used
    min_fine_reliable: float = 0.0  # keyframes: lost when fine tracking ran and found less than this fraction of the image static and reliable; 0 = not used
    candidates: int = 4  # relocalisation: keyframes tried per frame (most similar thumbnails first; the last good keyframe always among them)
    thumbnail: int = 32  # relocalisation: thumbnail width in pixels for the similarity ranking (zero-mean, unit-norm grey)
    ransac_iters: int = 200  # relocalisation: RANSAC samples of the rigid fit
    ransac_threshold: float = 0.05  # relocalisation: metres; a correspondence is an inlier when the fit moves it this close to its match
    min_inliers: int = 30  # relocalisation: a fit needs at least this many inlier correspondences ...
    min_inlier_fraction: float = 0.3  # ... and at least this fraction of the correspondences the flow gave
    min_overlap_agreeing: float = 0.05  # tracking check: an overlap in [this, min_overlap) passes when agreement >= confirm_consistent (relocalisation needs min_overlap)
    confirm_consistent: float = 0.6  # relocalisation: the fitted pose must pass the consistency check against its keyframe with at least this agreement (and min_overlap)


def frame_usable(rgb: Tensor, depth: Tensor, cfg: RecoveryConfig) -> tuple[bool, str]:
    """``rgb [3, H, W]`` in [0, 1], ``depth [H, W]`` metres: (usable, why not)."""
    valid = float((depth > 0).float().mean())
    if valid < cfg.min_valid_depth:
        return False, f"{100 * valid:.0f} % valid depth < recovery.min_valid_depth {100 * cfg.min_valid_depth:.0f} %"
    grey = rgb.float().mean(0)
    std = float(grey.std()) if grey.numel() > 1 else 0.0
    if std < cfg.min_image_std:
        return False, f"grey-level std {std:.3f} < recovery.min_image_std {cfg.min_image_std}"
    return True, ""


@dataclass
class Consistency:
    overlap: float  # fraction of the frame's static depth samples landing on valid static depth of the keyframe
    consistent: float  # fraction of those whose depth agrees
    samples: int  # the frame's static depth samples
    photometric: float = float("nan")  # NCC of the grey levels at the depth-consistent samples (nan: not computed)

    def passes(self, cfg: RecoveryConfig, min_consistent: Optional[float] = None, small_overlap: bool = False) -> bool:
        """``small_overlap``: a tracked frame's check (an overlap in [min_overlap_agreeing, min_overlap) passes with
        an agreement of at least confirm_consistent); relocalisation candidates need min_overlap."""
        need = cfg.min_consistent if min_consistent is None else min_consistent
        photo_ok = cfg.min_photometric < -0.999 or not self.photometric == self.photometric or \
            self.photometric >= cfg.min_photometric
        if not (self.samples > 0 and self.consistent >= need and photo_ok):
            return False
        if self.overlap >= cfg.min_overlap:
            return True
        return small_overlap and self.overlap >= cfg.min_overlap_agreeing and self.consistent >= cfg.confirm_consistent

    def __str__(self) -> str:
        p = "" if self.photometric != self.photometric else f", grey-level NCC {self.photometric:.2f}"
        return f"overlap {100 * self.overlap:.0f} %, depth agreement {100 * self.consistent:.0f} %{p}"


def depth_consistency(depth: Tensor, static: Optional[Tensor], pose_c2w: Tensor, ref_depth: Tensor,
                      ref_static: Optional[Tensor], ref_pose_c2w: Tensor, intr: Intrinsics, ref_intr: Intrinsics,
                      cfg: RecoveryConfig, grey: Optional[Tensor] = None, ref_grey: Optional[Tensor] = None
                      ) -> Consistency:
    """Check a pose: the frame's depth ``[H, W]`` (static pixels, every ``check_stride``-th) moved by ``pose_c2w``
    and ``ref_pose_c2w`` (``[4, 4]`` camera-to-world) into the reference keyframe (``ref_depth [h, w]`` at ``ref_intr``)
    and compared with its depth there (nearest pixel; dynamic pixels of either side left out). With ``grey [H, W]``
    and ``ref_grey [h, w]`` also the grey levels at the depth-consistent samples (their normalised cross-correlation:
    exposure changes do not matter, a wrong pose that happens to keep depths, as a yaw over a flat floor, does)."""
    s = max(1, int(cfg.check_stride))
    d = depth[::s, ::s].double().cpu()  # a few hundred samples: checked on the host, whatever the device
    vs = torch.arange(0, depth.shape[0], s, dtype=torch.float64)[: d.shape[0]]
    us = torch.arange(0, depth.shape[1], s, dtype=torch.float64)[: d.shape[1]]
    v, u = torch.meshgrid(vs, us, indexing="ij")
    ok = d > 0
    if static is not None:
        ok &= static[::s, ::s].cpu()
    n = int(ok.sum())
    if n == 0:
        return Consistency(0.0, 0.0, 0)
    z = d[ok]
    x = (u[ok] - intr.cx) / intr.fx * z
    y = (v[ok] - intr.cy) / intr.fy * z
    P = torch.stack([x, y, z, torch.ones_like(z)], 0)
    T = torch.linalg.inv(ref_pose_c2w.double().cpu()) @ pose_c2w.double().cpu()
    Q = T @ P
    zr = Q[2]
    front = zr > 1e-3
    ur = torch.round(ref_intr.fx * Q[0] / zr.clamp_min(1e-3) + ref_intr.cx)
    vr = torch.round(ref_intr.fy * Q[1] / zr.clamp_min(1e-3) + ref_intr.cy)
    h, w = ref_depth.shape
    inside = front & (ur >= 0) & (ur < w) & (vr >= 0) & (vr < h)
    ui, vi = ur[inside].long(), vr[inside].long()
    dref = ref_depth.double().cpu()[vi, ui]
    good = dref > 0
    if ref_static is not None:
        good &= ref_static.cpu()[vi, ui]
    m = int(good.sum())
    if m == 0:
        return Consistency(0.0, 0.0, n)
    err = (zr[inside][good] - dref[good]).abs()
    tol = torch.clamp(cfg.depth_tolerance * dref[good], min=cfg.depth_tolerance_min)
    agree = err <= tol
    photo = float("nan")
    if grey is not None and ref_grey is not None and int(agree.sum()) >= 20:
        g1 = grey[::s, ::s].double().cpu()[: d.shape[0], : d.shape[1]][ok.cpu()][inside][good][agree]
        g2 = ref_grey.double().cpu()[vi, ui][good][agree]
        g1, g2 = g1 - g1.mean(), g2 - g2.mean()
        den = float(g1.norm() * g2.norm())
        photo = float((g1 * g2).sum()) / den if den > 1e-12 else 0.0
    return Consistency(m / n, float(agree.double().mean()), n, photo)


def thumbnail(rgb: Tensor, width: int) -> Tensor:
    """``rgb [3, H, W]`` -> a zero-mean, unit-norm grey thumbnail ``[width * H / W]`` (flattened)."""
    grey = rgb.float().mean(0, keepdim=True)[None]
    H, W = grey.shape[-2:]
    h = max(1, round(width * H / W))
    t = torch.nn.functional.interpolate(grey, size=(h, width), mode="area").reshape(-1)
    t = t - t.mean()
    return t / t.norm().clamp_min(1e-6)


def rigid_fit(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """The rigid ``T [4, 4]`` minimising ``sum |T a_i - b_i|^2`` (Kabsch); ``A, B [N, 3]``."""
    ca, cb = A.mean(0), B.mean(0)
    H = (A - ca).T @ (B - cb)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = cb - R @ ca
    return T


def ransac_rigid(A: np.ndarray, B: np.ndarray, iters: int, threshold: float, seed: int = 0
                 ) -> tuple[Optional[np.ndarray], np.ndarray]:
    """Robust :func:`rigid_fit` of ``A -> B`` (``[N, 3]``): (T or None, inlier mask ``[N]``). Deterministic."""
    n = len(A)
    if n < 3:
        return None, np.zeros(n, bool)
    rng = np.random.default_rng(seed)
    best = np.zeros(n, bool)
    for _ in range(iters):
        idx = rng.choice(n, 3, replace=False)
        a, b = A[idx], B[idx]
        if np.linalg.norm(np.cross(a[1] - a[0], a[2] - a[0])) < 1e-6:
            continue
        T = rigid_fit(a, b)
        inl = np.linalg.norm(A @ T[:3, :3].T + T[:3, 3] - B, axis=1) < threshold
        if inl.sum() > best.sum():
            best = inl
    if best.sum() < 3:
        return None, best
    for _ in range(2):  # refit on the inliers, re-select
        T = rigid_fit(A[best], B[best])
        best = np.linalg.norm(A @ T[:3, :3].T + T[:3, 3] - B, axis=1) < threshold
        if best.sum() < 3:
            return None, best
    return rigid_fit(A[best], B[best]), best


@dataclass
class Relocalisation:
    pose_c2w: Tensor  # [4, 4] float64
    keyframe: int  # the keyframe it was matched against
    inliers: int
    check: Consistency


class Relocaliser:
    """Matches a frame against mapped keyframes (see the module docstring). Holds no state between calls except
    OpenCV's DIS object (rebuilt when pickled)."""

    def __init__(self, cfg: RecoveryConfig):
        self.cfg = cfg
        self._dis = None

    def __getstate__(self):
        return {"cfg": self.cfg, "_dis": None}

    def _flow(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        if self._dis is None:
            self._dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
        return self._dis.calc(a, b, None)

    @staticmethod
    def _grey_u8(rgb: Tensor) -> np.ndarray:
        return (rgb.float().mean(0).clamp(0, 1).cpu().numpy() * 255 + 0.5).astype(np.uint8)

    def rank(self, rgb: Tensor, thumbs: dict[int, Tensor], always: Optional[int] = None) -> list[int]:
        """Keyframes to try for ``rgb``, most similar thumbnail first (``always`` included)."""
        t = thumbnail(rgb, self.cfg.thumbnail)
        score = {k: float(t @ v) for k, v in thumbs.items() if v.shape == t.shape}
        order = sorted(score, key=lambda k: -score[k])[: max(1, self.cfg.candidates)]
        if always is not None and always in thumbs and always not in order:
            order = order[:-1] + [always] if len(order) >= self.cfg.candidates else order + [always]
        return order

    def match(self, rgb: Tensor, depth: Tensor, static: Optional[Tensor], kf_rgb: Tensor, kf_depth: Tensor,
              kf_static: Optional[Tensor], kf_pose_c2w: Tensor, intr: Intrinsics, seed: int = 0
              ) -> Optional[tuple[Tensor, int]]:
        """The frame's camera-to-world pose from one keyframe (both ``[3, h, w]`` / ``[h, w]`` at ``intr``), or None:
        (pose, inlier count)."""
        cfg = self.cfg
        flow = self._flow(self._grey_u8(kf_rgb), self._grey_u8(rgb))  # keyframe pixel -> frame pixel
        s = max(1, cfg.check_stride)
        h, w = kf_depth.shape
        v, u = np.mgrid[0:h:s, 0:w:s]
        zk = kf_depth.cpu().numpy()[v, u]
        ok = zk > 0
        if kf_static is not None:
            ok &= kf_static.cpu().numpy()[v, u]
        fu = u + flow[v, u, 0]
        fv = v + flow[v, u, 1]
        ui, vi = np.round(fu).astype(int), np.round(fv).astype(int)
        ok &= (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
        ui, vi = np.clip(ui, 0, w - 1), np.clip(vi, 0, h - 1)
        zf = depth.cpu().numpy()[vi, ui]
        ok &= zf > 0
        if static is not None:
            ok &= static.cpu().numpy()[vi, ui]
        if ok.sum() < cfg.min_inliers:
            return None

        def lift(uu, vv, zz):
            return np.stack([(uu - intr.cx) / intr.fx * zz, (vv - intr.cy) / intr.fy * zz, zz], 1)

        A = lift(fu[ok], fv[ok], zf[ok])  # frame camera
        B = lift(u[ok].astype(np.float64), v[ok].astype(np.float64), zk[ok])  # keyframe camera
        T, inl = ransac_rigid(A, B, cfg.ransac_iters, cfg.ransac_threshold, seed)
        if T is None or inl.sum() < max(cfg.min_inliers, cfg.min_inlier_fraction * len(A)):
            return None
        pose = kf_pose_c2w.double().cpu() @ torch.from_numpy(T)
        return pose, int(inl.sum())
