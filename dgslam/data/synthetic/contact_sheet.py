"""Contact sheet: a PNG grid of colour, depth (colour-mapped), dynamic mask and semantic prior per preset."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from dgslam.data.synthetic.generate import build_world, frame_images
from dgslam.data.synthetic.preset import load_preset
from dgslam.utils.image_io import write_image_atomic


def depth_colormap(depth: np.ndarray, depth_scale: float, max_depth: float = 6.0) -> np.ndarray:
    """16-bit depth ``[H, W]`` -> RGB ``[H, W, 3]`` uint8 (turbo, near = blue), invalid = black."""
    z = depth.astype(np.float32) / depth_scale
    img = cv2.applyColorMap(np.clip(z / max_depth * 255, 0, 255).astype(np.uint8), cv2.COLORMAP_TURBO)[..., ::-1].copy()
    img[depth == 0] = 0
    return img


def label_tile(img: np.ndarray, text: str) -> np.ndarray:
    """``img`` with ``text`` written in its top-left corner (white on a black outline)."""
    img = img.copy()
    cv2.putText(img, text, (5, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(img, text, (5, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def contact_sheet(presets: list[str], frames_per_preset: int = 2, tile_width: int = 320, overrides=(), progress: bool = True) -> np.ndarray:
    """Render ``frames_per_preset`` evenly spaced frames of each preset -> RGB grid ``[rows * h, 4 * w, 3]``."""
    rows = []
    jobs = [(p, k) for p in presets for k in range(frames_per_preset)]
    worlds = {}
    for p, k in tqdm(jobs, desc="contact sheet", disable=not progress):
        if p not in worlds:
            worlds[p] = build_world(load_preset(p, overrides))
        w = worlds[p]
        n = w.cfg.num_frames
        i = int(round((k + 0.5) / frames_per_preset * (n - 1)))
        f = frame_images(w, i)
        th = int(round(tile_width * f.rgb.shape[0] / f.rgb.shape[1]))
        dyn_frac = (f.dynamic > 0).mean()
        tiles = [
            label_tile(f.rgb, f"{w.cfg.name} #{i}"),
            label_tile(depth_colormap(f.depth, w.cfg.sensor.depth_scale), "depth"),
            label_tile(np.repeat(f.dynamic[..., None], 3, 2), f"dynamic {dyn_frac:.0%}"),
            label_tile(np.repeat(f.semantic[..., None], 3, 2), "semantic prior"),
        ]
        tiles = [cv2.resize(t, (tile_width, th), interpolation=cv2.INTER_AREA) for t in tiles]
        rows.append(np.concatenate(tiles, 1))
    return np.concatenate(rows, 0)


def write_contact_sheet(path: str | Path, presets: list[str], frames_per_preset: int = 2, tile_width: int = 320, overrides=()) -> Path:
    """Render :func:`contact_sheet` and write it as PNG (atomically)."""
    img = contact_sheet(presets, frames_per_preset, tile_width, overrides)
    write_image_atomic(path, img)
    return Path(path)
