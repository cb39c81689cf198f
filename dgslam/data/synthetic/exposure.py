"""Colour camera of the realistic sensor: auto-exposure, vignetting, lens blur, shot/read noise, Bayer, response.

Pipeline of one frame (linear light in, 8-bit RGB out)::

    x = gain * vignette(u, v) * linear              linear = render ** gamma, so gain 1 reproduces the render
    x = GaussianBlur(x, optics_blur_px)             lens point-spread function
    raw = RGGB mosaic of x + N(0, sqrt(shot^2 x + read^2) / 255)   photon and read noise per photosite
    raw = clip(raw, 0, 1); rgb = edge-aware demosaic (OpenCV), 8-bit saturation before the response
    out = rgb ** (1 / gamma)                         camera response curve
    out = out + sharpen * (out - GaussianBlur(out, sharpen_px))   the image processor's edge enhancement
    out = round(255 * out), clipped                 8 bit

The auto-exposure gain of frame ``i`` comes from a controller run once over the whole sequence on a
small metering render of every frame (:func:`auto_exposure`), so each frame can still be made on its own.
"""
from __future__ import annotations

import cv2
import numpy as np

from dgslam.data.synthetic.config import SensorConfig


def vignette(height: int, width: int, strength: float) -> np.ndarray:
    """``[H, W]`` float32 light falloff ``1 - strength * (r / r_corner)^2`` about the image centre."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    cu, cv = (width - 1) / 2, (height - 1) / 2
    r2 = ((u - cu) ** 2 + (v - cv) ** 2) / max(cu * cu + cv * cv, 1e-12)
    return (1 - strength * r2).astype(np.float32)


def response(x: np.ndarray, gamma: float) -> np.ndarray:
    """Camera response ``x^(1/gamma)`` of linear values in [0, 1] (clipped)."""
    return np.power(np.clip(x, 0, 1), 1.0 / gamma)


def auto_exposure(linear_means: list[np.ndarray], cfg: SensorConfig, rng: np.random.Generator) -> np.ndarray:
    """Gain ``[N]`` of every frame from metering images ``linear_means`` (``[h, w, 3]`` linear light each).

    The metered brightness of frame ``i`` is the mean output ``response(gain_i * vignette * linear_i)``;
    the next gain corrects ``ae_rate`` of the log error to ``ae_target`` (in gain units: times ``gamma``)
    plus a random walk of std ``ae_drift``, clamped to ``ae_gain_range``. The first gain is the settled one.
    """
    lo, hi = cfg.ae_gain_range

    def metered(g, lin):
        return float(response(g * lin, cfg.gamma).mean())

    lin = [m * vignette(m.shape[0], m.shape[1], cfg.vignetting)[..., None] for m in linear_means]
    g = 1.0
    for _ in range(8):  # settle on the first frame
        b = max(metered(g, lin[0]), 1e-4)
        g = float(np.clip(g * (cfg.ae_target / b) ** cfg.gamma, lo, hi))
    gains = np.empty(len(lin))
    for i, m in enumerate(lin):
        gains[i] = g
        b = max(metered(g, m), 1e-4)
        step = cfg.gamma * cfg.ae_rate * np.log(cfg.ae_target / b) + cfg.ae_drift * rng.standard_normal()
        g = float(np.clip(g * np.exp(step), lo, hi))
    return gains


def measure_color_realistic(linear: np.ndarray, gain: float, cfg: SensorConfig, rng: np.random.Generator) -> np.ndarray:
    """Linear light ``[H, W, 3]`` (render colours ** gamma) -> 8-bit RGB ``[H, W, 3]`` through the pipeline above."""
    H, W = linear.shape[:2]
    x = linear.astype(np.float32) * (gain * vignette(H, W, cfg.vignetting))[..., None]
    if cfg.optics_blur_px > 0:
        x = cv2.GaussianBlur(x, (0, 0), cfg.optics_blur_px, borderType=cv2.BORDER_REFLECT)
    noise = rng.standard_normal((H, W) if cfg.bayer else (H, W, 3)).astype(np.float32)
    if cfg.bayer:
        raw = np.empty((H, W), np.float32)
        raw[0::2, 0::2] = x[0::2, 0::2, 0]
        raw[0::2, 1::2] = x[0::2, 1::2, 1]
        raw[1::2, 0::2] = x[1::2, 0::2, 1]
        raw[1::2, 1::2] = x[1::2, 1::2, 2]
    else:
        raw = x
    if cfg.noise:
        std = np.sqrt(cfg.shot_noise**2 * np.maximum(raw, 0) + cfg.read_noise**2) / 255.0
        raw = raw + std * noise
    raw = np.clip(raw, 0, 1)
    if cfg.bayer:  # RGGB at the top left is OpenCV's "BG" pattern (named after the second row's second and third pixels)
        rgb = cv2.cvtColor(np.round(raw * 65535).astype(np.uint16), cv2.COLOR_BayerBG2RGB_EA).astype(np.float32) / 65535
    else:
        rgb = raw
    out = response(rgb, cfg.gamma).astype(np.float32)
    if cfg.sharpen > 0:  # the image processor's edge enhancement (unsharp mask on the output image)
        out = out + cfg.sharpen * (out - cv2.GaussianBlur(out, (0, 0), cfg.sharpen_px, borderType=cv2.BORDER_REFLECT))
    return np.clip(np.round(255 * out), 0, 255).astype(np.uint8)
