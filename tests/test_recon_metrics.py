"""Reconstruction metrics (NICE-SLAM protocol) against known geometry, and render metrics of a run folder."""
from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from dgslam.eval.recon import recon_metrics, recon_metrics_points, sample_mesh_surface
from dgslam.eval.render_metrics import psnr_ssim, render_metrics
from dgslam.utils.image_io import write_image_atomic


def _plane(z: float) -> trimesh.Trimesh:
    v = np.array([[0, 0, z], [1, 0, z], [1, 1, z], [0, 1, z]], dtype=np.float64)
    return trimesh.Trimesh(vertices=v, faces=np.array([[0, 1, 2], [0, 2, 3]]), process=False)


@pytest.mark.parametrize("shift,n", [(0.01, 200_000), (0.03, 50_000)])
def test_mesh_against_itself_shifted(tmp_path, shift, n):
    a, b = tmp_path / "a.ply", tmp_path / "b.ply"
    _plane(0.0).export(a)
    _plane(shift).export(b)
    r = recon_metrics(a, b, n_points=n)
    # nearest-sample distance = sqrt(shift^2 + lateral^2): the lateral part (sample spacing 2-4 mm) adds a little
    assert shift * 100 <= r.accuracy_cm < shift * 100 + 0.1
    assert shift * 100 <= r.completion_cm < shift * 100 + 0.1
    assert r.completion_ratio == pytest.approx(100.0)
    assert r.n_mesh == r.n_gt == n


def test_completion_ratio_counts_within_5cm(tmp_path):
    gt = np.random.default_rng(0).random((20_000, 3))
    rec = gt[gt[:, 0] < 0.5]  # half the scene reconstructed exactly
    r = recon_metrics_points(rec, gt)
    assert r.accuracy_cm == pytest.approx(0.0, abs=1e-9)
    assert 50.0 < r.completion_ratio < 60.0  # the missing half's points near x = 0.5 are within 5 cm
    assert r.completion_cm > 5.0


def test_point_cloud_ground_truth_is_subsampled(tmp_path):
    pts = np.random.default_rng(1).random((60_000, 3))
    trimesh.PointCloud(pts).export(tmp_path / "gt.ply")
    _plane(0.5).export(tmp_path / "m.ply")
    r = recon_metrics(tmp_path / "m.ply", tmp_path / "gt.ply", n_points=20_000)
    assert r.n_gt == 20_000 and r.n_mesh == 20_000
    with pytest.raises(ValueError, match="not found"):
        recon_metrics(tmp_path / "missing.ply", tmp_path / "gt.ply")


def test_surface_samples_are_area_uniform():
    v = np.array([[0, 0, 0], [2, 0, 0], [2, 1, 0], [0, 1, 0], [3, 0, 0], [3.5, 0, 0], [3.5, 0.5, 0]], dtype=float)
    f = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6]])  # area 2 + 0.125
    p = sample_mesh_surface(v, f, 100_000, np.random.default_rng(0))
    frac_small = (p[:, 0] > 2.5).mean()
    assert frac_small == pytest.approx(0.125 / 2.125, abs=0.005)


def test_render_metrics_over_static_pixels(tmp_path):
    rng = np.random.default_rng(2)
    inp = rng.random((30, 40, 3))
    ren = inp.copy()
    mask = np.zeros((30, 40), np.uint8)
    mask[:, 30:] = 255
    ren[:, 30:] = 0.0  # wrong only where dynamic
    ren[:, :30] += 0.01  # a small error on static pixels: PSNR = 40 dB (before 8-bit rounding)
    kd = tmp_path / "keyframes"
    u8 = lambda x: (np.clip(x, 0, 1) * 255 + 0.5).astype(np.uint8)  # noqa: E731
    write_image_atomic(kd / "000000_render.png", u8(ren))
    write_image_atomic(kd / "000000_input.png", u8(inp))
    write_image_atomic(kd / "000000_mask.png", mask)
    m = render_metrics(tmp_path)
    assert m.n == 1
    assert 37.0 < m.psnr < 43.0
    assert m.ssim > 0.95
    p, s = psnr_ssim(inp, inp, np.ones((30, 40), bool))
    assert p == float("inf") and s == pytest.approx(1.0)
    with pytest.raises(ValueError, match="no keyframes"):
        render_metrics(tmp_path / "nothing")
