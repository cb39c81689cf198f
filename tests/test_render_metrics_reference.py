"""The evaluation's PSNR/SSIM (dgslam/eval/render_metrics.py) against scikit-image's, the field's reference."""
import numpy as np
import pytest

from dgslam.eval.render_metrics import psnr_ssim


def test_psnr_and_ssim_agree_with_scikit_image():
    skm = pytest.importorskip("skimage.metrics")
    rng = np.random.default_rng(3)
    target = rng.random((60, 80, 3))
    target = (target + np.roll(target, 1, 0) + np.roll(target, 1, 1)) / 3  # some structure
    render = np.clip(target + 0.05 * rng.standard_normal(target.shape), 0, 1)
    static = np.ones((60, 80), bool)
    psnr, ssim = psnr_ssim(render, target, static)
    assert psnr == pytest.approx(skm.peak_signal_noise_ratio(target, render, data_range=1.0), abs=1e-9)
    _, full = skm.structural_similarity(target, render, channel_axis=2, data_range=1.0, gaussian_weights=True,
                                        sigma=1.5, use_sample_covariance=False, full=True)
    # the interior (away from the 5-pixel border where the paddings differ), as a masked mean over static pixels
    inner = np.zeros_like(static)
    inner[5:-5, 5:-5] = True
    _, ssim_inner = psnr_ssim(render, target, inner)
    assert ssim_inner == pytest.approx(full.mean(2)[inner].mean(), abs=1e-9)
    # a masked-out region changes PSNR the way scikit-image sees the remaining pixels
    static[:, :40] = False
    p2, _ = psnr_ssim(render, target, static)
    assert p2 == pytest.approx(skm.peak_signal_noise_ratio(target[:, 40:], render[:, 40:], data_range=1.0), abs=1e-9)
