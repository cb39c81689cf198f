"""Depth camera of the realistic sensor: a Kinect v1-style structured-light disparity sensor.

One depth frame is a global-shutter snapshot at its own timestamp. From the true depth ``z``:

1. axial noise ``N(0, depth_sigma(z))`` (the ideal model's, :func:`dgslam.data.synthetic.sensor.depth_sigma`);
2. flying pixels: a reading next to a depth edge (``edge_threshold``) reads, with ``flying_pixel_prob``, a
   random mix of the nearest and farthest depth of its 3 x 3 neighbourhood;
3. disparity quantisation ``d = round(f b / z * subpixel) / subpixel``, ``z = f b / d``: the step grows as
   ``z^2 / (f b subpixel)`` (2.9 mm at 1 m, 26 mm at 3 m with the defaults);
4. the projector's shadow: the IR projector sits ``disparity_baseline`` to the camera's left, so a surface
   is unlit where a nearer one on its left hides it from the projector (:func:`projector_shadow`), and the
   registration border (``depth_border``) has no depth;
5. holes, drawn with one smooth random field (``hole_blob_px``) so they come in blobs: surfaces seen at
   grazing angles (``grazing_angle``), weak IR returns from dark surfaces (``dark_return``: reflectance
   times cos(incidence) over z^2), glossy objects (saturated head-on within ``glossy_angle``, holes
   elsewhere with ``glossy_dropout_prob``); plus the ideal model's edge band and random dropouts and range.
"""
from __future__ import annotations

import cv2
import numpy as np
from scipy.special import ndtr

from dgslam.data.synthetic.config import SensorConfig
from dgslam.data.synthetic.render import RenderOutput
from dgslam.data.synthetic.sensor import depth_edges, depth_sigma, edge_dropout


def disparity_quantize(z: np.ndarray, cfg: SensorConfig) -> np.ndarray:
    """Depth ``[...]`` metres -> depth after Kinect disparity quantisation (0 stays 0)."""
    fb = cfg.disparity_focal_px * cfg.disparity_baseline
    d = np.where(z > 0, fb / np.maximum(z, 1e-9), 0.0)
    dq = np.round(d * cfg.disparity_subpixel) / cfg.disparity_subpixel
    return np.where(dq > 0, fb / np.maximum(dq, 1e-12), 0.0)


def disparity_step(z: np.ndarray, cfg: SensorConfig) -> np.ndarray:
    """Depth step (metres) between neighbouring disparity levels at depth ``z``: ``z^2 / (f b subpixel)``."""
    return np.asarray(z, float) ** 2 / (cfg.disparity_focal_px * cfg.disparity_baseline * cfg.disparity_subpixel)


def projector_shadow(z: np.ndarray, fx: float, baseline: float) -> np.ndarray:
    """``[H, W]`` bool: pixels the projector cannot light (projector ``baseline`` metres left of the camera, focal ``fx`` px).

    A pixel at column ``u`` and depth ``z`` is lit along the projector column ``p = u + fx * baseline / z``;
    scanning a row left to right, a pixel whose ``p`` is below the running maximum of the ``p`` before it is
    hidden behind a nearer surface (the band right of a near edge, ``fx b (1/z_near - 1/z_far)`` px wide).
    """
    H, W = z.shape
    p = np.where(z > 0, np.arange(W)[None] + fx * baseline / np.maximum(z, 1e-6), -np.inf)
    before = np.maximum.accumulate(p, axis=1)
    before = np.concatenate([np.full((H, 1), -np.inf), before[:, :-1]], 1)
    return (z > 0) & (p < before - 0.5)  # half a pixel of tolerance: neighbours on one slanted surface are not shadowed


def border_mask(height: int, width: int, border: list[int]) -> np.ndarray:
    """``[H, W]`` bool, True inside the ``[left, top, right, bottom]`` border (pixels at 640 x 480, scaled)."""
    sx, sy = width / 640.0, height / 480.0
    l, t, r, b = (int(round(v * s)) for v, s in zip(border, (sx, sy, sx, sy)))
    m = np.zeros((height, width), bool)
    m[:, :l] = True
    m[:t] = True
    if r > 0:
        m[:, width - r :] = True
    if b > 0:
        m[height - b :] = True
    return m


def smooth_uniform(shape: tuple[int, int], sigma: float, rng: np.random.Generator) -> np.ndarray:
    """``[H, W]`` random field, uniform on [0, 1] at every pixel, correlated over about ``sigma`` pixels."""
    g = rng.standard_normal(shape).astype(np.float32)
    if sigma > 0:
        g = cv2.GaussianBlur(g, (0, 0), sigma, borderType=cv2.BORDER_REFLECT)
        g /= max(float(g.std()), 1e-12)
    return ndtr(g)


def hole_probability(r: RenderOutput, cfg: SensorConfig, ir_reflectance: np.ndarray, glossy: np.ndarray) -> np.ndarray:
    """``[H, W]`` probability that a reading is lost to grazing incidence, a dark surface or a glossy one.

    ``ir_reflectance [M]`` and ``glossy [M]`` (bool) per material id.
    """
    z = r.depth.astype(np.float64)
    d = r.ray_dir.astype(np.float64)
    n = r.normal.astype(np.float64)
    cos = np.abs((d * n).sum(-1)) / np.maximum(np.linalg.norm(d, axis=-1) * np.linalg.norm(n, axis=-1), 1e-12)
    theta = np.degrees(np.arccos(np.clip(cos, 0, 1)))
    a0, a1 = cfg.grazing_angle
    p = np.clip((theta - a0) / max(a1 - a0, 1e-6), 0, 1)
    if cfg.dark_return > 0:
        ret = ir_reflectance[r.material] * cos / np.maximum(z, 1e-3) ** 2
        p = np.maximum(p, np.clip(1 - ret / cfg.dark_return, 0, 1))
    g = glossy[r.material]
    p = np.where(g, np.maximum(p, np.where(theta < cfg.glossy_angle, 1.0, cfg.glossy_dropout_prob)), p)
    return np.where(z > 0, p, 0.0)


def measure_depth_realistic(
    r: RenderOutput, cfg: SensorConfig, rng: np.random.Generator, ir_reflectance: np.ndarray, glossy: np.ndarray, fx: float
) -> np.ndarray:
    """Noise-free render of the depth frame (depth, normals, materials, rays) -> 16-bit depth image (0 = invalid).

    ``fx`` is the image's focal length in pixels (the projector shadow's width scales with it).
    """
    z = r.depth.astype(np.float64)
    H, W = z.shape
    noise = rng.standard_normal(z.shape)
    drop_u = rng.random(z.shape)
    mix_u = rng.random(z.shape)
    fly_u = rng.random(z.shape)
    field = smooth_uniform(z.shape, cfg.hole_blob_px, rng)
    zm = z.copy()
    if cfg.noise:
        zm = zm + noise * depth_sigma(z, cfg)
    edges = depth_edges(z, cfg.edge_threshold)
    if cfg.noise and cfg.flying_pixel_prob > 0:
        k = np.ones((3, 3), np.uint8)
        z32 = z.astype(np.float32)
        near = cv2.erode(np.where(z32 > 0, z32, np.float32(1e6)), k, borderType=cv2.BORDER_REPLICATE)
        far = cv2.dilate(z32, k, borderType=cv2.BORDER_REPLICATE)
        fly = edges & (fly_u < cfg.flying_pixel_prob) & (z > 0) & (near < 1e5)
        zm = np.where(fly, near + mix_u * (far - near), zm)
    zm = disparity_quantize(zm, cfg)
    valid = (z >= cfg.depth_min) & (z <= cfg.depth_max) & (zm > 0)
    valid &= ~border_mask(H, W, cfg.depth_border)
    if cfg.projector_shadow:
        valid &= ~projector_shadow(z, fx, cfg.disparity_baseline)
    if cfg.noise:
        valid &= ~(edge_dropout(edges, cfg, drop_u) | (field < hole_probability(r, cfg, ir_reflectance, glossy)))
    q = np.round(zm * cfg.depth_scale)
    return np.where(valid, np.clip(q, 0, 65535), 0).astype(np.uint16)
