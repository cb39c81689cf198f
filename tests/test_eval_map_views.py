"""Common-view map scores (dgslam/eval/map_views.py): a map rendered from the right pose scores against an image made
from the same render; an auto-exposure change is undone by the gain/offset fit and costs exactly its PSNR without it;
a static mask of the ground truth removes the pixels it marks; a frame without a pose is counted, not scored."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch

from dgslam.data.cameras import CameraModel
from dgslam.data.frame import Frame
from dgslam.eval.map_views import map_view_scores
from dgslam.eval.trajectory import Trajectory
from dgslam.geometry.camera import Intrinsics
from dgslam.render.render import render
from render_scenes import textured_wall_scene

INTR = Intrinsics(fx=80.0, fy=80.0, cx=39.5, cy=29.5, width=80, height=60)


class _Seq:
    """The part of a loaded sequence map_view_scores reads: path, timestamps, frames, geometry (unused: no masks)."""

    def __init__(self, path, images, stamps):
        self.path, self.timestamps, self._images = path, np.asarray(stamps, np.float64), images

    def __getitem__(self, i):
        return Frame(index=i, timestamp=float(self.timestamps[i]), rgb=self._images[i],
                     depth=np.ones(self._images[i].shape[:2], np.float32), intrinsics=INTR, name=f"{i:06d}")


def _poses(n):
    P = np.tile(np.eye(4), (n, 1, 1))
    P[:, 0, 3] = np.linspace(-0.1, 0.1, n)
    return P


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    d = tmp_path_factory.mktemp("mapviews")
    gmap = textured_wall_scene()
    gmap.export_ply(d / "map.ply")
    P = _poses(3)
    imgs = []
    for T in P:
        with torch.no_grad():
            c = render(gmap, INTR, torch.as_tensor(np.linalg.inv(T), dtype=torch.float32), backend="torch").color
        imgs.append(c.detach().permute(1, 2, 0).clamp(0, 1).numpy().astype(np.float32))
    return d, imgs, P


def test_exact_views_and_exposure(scene, one_torch_thread):
    d, imgs, P = scene
    # views 0 and 1 seen with a gain/offset (auto-exposure), kept inside [0, 1] so nothing clips
    seen = [0.8 * im + 0.1 for im in imgs]
    seq = _Seq(d / "seq", seen, [0.0, 1.0, 2.0])
    est = Trajectory(np.array([0.0, 1.0]), P[:2])  # no pose for frame 2
    fit = map_view_scores(d / "map.ply", est, seq, [0, 1, 2], max_dt=0.02)
    assert fit.missing == [2] and fit.n == 2
    for r in fit.per_frame:
        assert r["gain"] == pytest.approx(0.8, abs=1e-4) and r["offset"] == pytest.approx(0.1, abs=1e-4)
        assert r["psnr"] > 60  # the render up to float rounding
    raw = map_view_scores(d / "map.ply", est, seq, [0, 1], max_dt=0.02, fit_exposure=False)
    for r, im, s in zip(raw.per_frame, imgs, seen):
        mse = float(((np.clip(im, 0, 1).astype(np.float64) - s) ** 2).mean())
        assert r["psnr"] == pytest.approx(10 * math.log10(1 / mse), abs=0.05)


def test_ground_truth_dynamic_pixels_are_left_out(scene, one_torch_thread, tmp_path):
    d, imgs, P = scene
    from dgslam.data.images import FrameGeometry

    # a 'moving object' painted over the left half of the frame, marked dynamic in the ground truth's mask
    img = imgs[0].copy()
    img[:, :40] = 1.0 - img[:, :40]
    (tmp_path / "dynamic_mask").mkdir()
    m = np.zeros((60, 80), np.uint8)
    m[:, :40] = 255
    cv2.imwrite(str(tmp_path / "dynamic_mask" / "000000.png"), m)
    seq = _Seq(tmp_path, [img], [0.0])
    seq.geometry = FrameGeometry(camera=CameraModel(INTR))
    est = Trajectory(np.array([0.0]), P[:1])
    r = map_view_scores(d / "map.ply", est, seq, [0], fit_exposure=False)
    assert r.per_frame[0]["psnr"] > 60
    (tmp_path / "dynamic_mask" / "000000.png").unlink()
    (tmp_path / "dynamic_mask").rmdir()
    assert map_view_scores(d / "map.ply", est, seq, [0], fit_exposure=False).per_frame[0]["psnr"] < 20
