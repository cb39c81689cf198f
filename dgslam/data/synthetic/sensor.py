"""Kinect-like sensor model: depth noise, quantisation, range limits, edge dropouts, colour noise, prior errors."""
from __future__ import annotations

import cv2
import numpy as np

from dgslam.data.synthetic.config import PriorConfig, SensorConfig


def depth_sigma(z: np.ndarray, cfg: SensorConfig) -> np.ndarray:
    """Axial noise std (metres) at depth ``z`` (metres): ``base + quad * (z - depth_min)^2``."""
    return cfg.depth_sigma_base + cfg.depth_sigma_quad * np.maximum(z - cfg.depth_min, 0.0) ** 2


def depth_edges(z: np.ndarray, threshold: float) -> np.ndarray:
    """``[H, W]`` bool: pixels whose depth differs from a 4-neighbour by more than ``threshold * z`` (or borders a hole)."""
    e = np.zeros(z.shape, bool)
    for a, b, sl_a, sl_b in (
        (z[:, 1:], z[:, :-1], (slice(None), slice(1, None)), (slice(None), slice(None, -1))),
        (z[1:, :], z[:-1, :], (slice(1, None), slice(None)), (slice(None, -1), slice(None))),
    ):
        zmin = np.minimum(a, b)
        jump = (np.abs(a - b) > threshold * np.maximum(zmin, 1e-6)) | ((a > 0) != (b > 0))
        e[sl_a] |= jump
        e[sl_b] |= jump
    return e


def edge_dropout(edges: np.ndarray, cfg: SensorConfig, drop_u: np.ndarray) -> np.ndarray:
    """``[H, W]`` bool readings lost: inside the band of ``edge_dropout_width`` around ``edges`` with
    ``edge_dropout_prob``, elsewhere with ``random_dropout_prob`` (``drop_u [H, W]`` uniform draws)."""
    band = edges
    if cfg.edge_dropout_width > 0:
        k = 2 * cfg.edge_dropout_width + 1
        band = cv2.dilate(edges.astype(np.uint8), np.ones((k, k), np.uint8)).astype(bool)
    return np.where(band, drop_u < cfg.edge_dropout_prob, drop_u < cfg.random_dropout_prob)


def measure_depth(z: np.ndarray, cfg: SensorConfig, rng: np.random.Generator) -> np.ndarray:
    """True depth ``[H, W]`` metres (0 = no hit) -> 16-bit depth image (units of ``1 / depth_scale`` m, 0 = invalid)."""
    zm = z.astype(np.float64)
    noise = rng.standard_normal(z.shape)
    drop_u = rng.random(z.shape)
    if cfg.noise:
        zm = zm + noise * depth_sigma(zm, cfg)
    valid = (z >= cfg.depth_min) & (z <= cfg.depth_max) & (zm > 0)
    if cfg.noise:
        valid &= ~edge_dropout(depth_edges(z, cfg.edge_threshold), cfg, drop_u)
    q = np.round(zm * cfg.depth_scale)
    q = np.where(valid, np.clip(q, 0, 65535), 0)
    return q.astype(np.uint16)


def measure_color(rgb: np.ndarray, cfg: SensorConfig, rng: np.random.Generator) -> np.ndarray:
    """Shaded colour ``[H, W, 3]`` in [0, 1] -> 8-bit RGB with additive Gaussian noise."""
    x = rgb * 255.0
    noise = rng.standard_normal(rgb.shape)
    if cfg.noise and cfg.color_noise > 0:
        x = x + cfg.color_noise * noise
    return np.clip(np.round(x), 0, 255).astype(np.uint8)


def semantic_prior(person: np.ndarray, cfg: PriorConfig, rng: np.random.Generator) -> np.ndarray:
    """Person mask ``[H, W]`` bool -> the prior a segmenter would give (8-bit, 255 = person), with the preset's errors."""
    miss = rng.random() < cfg.missed_frame_prob
    m = person.astype(np.uint8)
    if miss:
        m[:] = 0
    elif cfg.dilate_px != 0:
        r = abs(cfg.dilate_px)
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        m = cv2.dilate(m, kernel) if cfg.dilate_px > 0 else cv2.erode(m, kernel)
    return (m * 255).astype(np.uint8)
