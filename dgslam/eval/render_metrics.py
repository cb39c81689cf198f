"""Rendering quality of a run: PSNR and SSIM of the rendered keyframes against the inputs, over static pixels.

A run folder (``scripts/run_slam.py``) holds ``keyframes/<frame>_render.png``, ``<frame>_input.png`` and
``<frame>_mask.png`` (255 = dynamic in the motion mask). PSNR is computed over static pixels (all channels);
SSIM is the per-pixel SSIM map (Gaussian window 11, sigma 1.5, :func:`dgslam.mapping.losses.ssim_map`) averaged
over static pixels.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch

from dgslam.mapping.losses import ssim_map


@dataclass
class RenderMetrics:
    """Mean PSNR (dB) and SSIM over keyframes, and the per-keyframe values."""

    psnr: float
    ssim: float
    n: int
    per_frame: list[dict] = field(default_factory=list)

    def to_json(self) -> dict:
        return {"psnr": self.psnr, "ssim": self.ssim, "n": self.n, "per_frame": self.per_frame}

    def table(self) -> str:
        return f"rendering over static pixels: PSNR {self.psnr:.2f} dB, SSIM {self.ssim:.4f} ({self.n} keyframes)"


def psnr_ssim(render: np.ndarray, target: np.ndarray, static: np.ndarray) -> tuple[float, float]:
    """PSNR (dB) and SSIM of ``render``/``target`` ``[H, W, 3]`` in [0, 1] over ``static [H, W]`` bool pixels."""
    if not static.any():
        return float("nan"), float("nan")
    diff = (render - target)[static]
    mse = float((diff**2).mean())
    psnr = float("inf") if mse == 0 else 10 * math.log10(1.0 / mse)
    s = ssim_map(torch.from_numpy(render).permute(2, 0, 1).double(), torch.from_numpy(target).permute(2, 0, 1).double())
    ssim = float(s.mean(0).numpy()[static].mean())
    return psnr, ssim


def _read(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError(f"cannot read image {path}")
    if img.ndim == 3:
        img = img[..., ::-1]
    return np.ascontiguousarray(img)


def render_metrics(run_dir: str | os.PathLike) -> RenderMetrics:
    """PSNR/SSIM over the keyframe images of a run folder (see the module docstring).

    Raises:
        ValueError: no ``keyframes/*_render.png`` in the folder, or a missing partner image.
    """
    kdir = Path(run_dir) / "keyframes"
    renders = sorted(kdir.glob("*_render.png"))
    if not renders:
        raise ValueError(f"{run_dir}: no keyframes/*_render.png (not a run folder of scripts/run_slam.py?)")
    rows = []
    for r in renders:
        stem = r.name[: -len("_render.png")]
        inp, msk = kdir / f"{stem}_input.png", kdir / f"{stem}_mask.png"
        for p in (inp, msk):
            if not p.is_file():
                raise ValueError(f"{r}: its partner {p.name} is missing")
        ren = _read(r).astype(np.float64) / 255.0
        tgt = _read(inp).astype(np.float64) / 255.0
        static = _read(msk) < 128
        if ren.shape != tgt.shape or static.shape != ren.shape[:2]:
            raise ValueError(f"{r}: render {ren.shape}, input {tgt.shape} and mask {static.shape} differ in size")
        p, s = psnr_ssim(ren, tgt, static)
        rows.append({"keyframe": stem, "psnr": p, "ssim": s, "static_fraction": float(static.mean())})
    ok = [row for row in rows if math.isfinite(row["psnr"])]
    psnr = float(np.mean([row["psnr"] for row in ok])) if ok else float("nan")
    ssim = float(np.mean([row["ssim"] for row in ok])) if ok else float("nan")
    return RenderMetrics(psnr=psnr, ssim=ssim, n=len(ok), per_frame=rows)
