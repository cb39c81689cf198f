"""Rendering quality of a finished map at views chosen by the caller: the same frames for every run being compared.

:func:`dgslam.eval.render_metrics.render_metrics` scores a run on its own keyframes, so two runs of one sequence whose
keyframe sets differ (a run that lost and relocalised, say) are scored on different views. Here the caller names the
frames: each run's saved map (``map.ply``) is rendered from that run's own estimated pose of each frame
(``traj_est.txt``, associated by time stamp) and compared with the input image over static pixels. Static pixels are
those the sequence's ground-truth ``dynamic_mask/<frame>.png`` marks static where the folder has them (the synthetic
benchmark), else every pixel (a static scene such as fr1/rpy). A frame the run has no pose for is not scored and is
counted in ``missing``.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence as Seq

import numpy as np
import torch

from dgslam.data.association import associate
from dgslam.eval.render_metrics import psnr_ssim
from dgslam.eval.trajectory import Trajectory
from dgslam.gaussians.map import GaussianMap
from dgslam.mapping.keyframe import downscale_images, downscale_intrinsics
from dgslam.masks.evaluate import gt_dynamic_of_frame
from dgslam.render.config import RenderConfig
from dgslam.render.render import render_from_config


@dataclass
class MapViewScore:
    """Mean PSNR (dB) / SSIM over the scored views, the views scored and those without a pose."""

    psnr: float
    ssim: float
    n: int
    missing: list[int] = field(default_factory=list)  # sequence indices the run has no pose for
    per_frame: list[dict] = field(default_factory=list)

    def to_json(self) -> dict:
        return {"psnr": self.psnr, "ssim": self.ssim, "n": self.n, "missing": self.missing, "per_frame": self.per_frame}


def map_view_scores(map_ply: str | os.PathLike, est: Trajectory, seq, frames: Seq[int], render_cfg=None,
                    max_dt: float = 0.02, downscale: int = 1, fit_exposure: bool = True,
                    device: str | torch.device = "cpu") -> MapViewScore:
    """Render ``map_ply`` at sequence frames ``frames`` from ``est``'s poses and score them against the inputs.

    Args:
        map_ply: a run's ``map.ply`` (3DGS layout).
        est: the run's camera-to-world trajectory (``traj_est.txt``).
        seq: the :class:`dgslam.data.sequence.Sequence` the run read, without faults (its frames are the targets).
        frames: indices into ``seq``.
        render_cfg: a :class:`dgslam.render.config.RenderConfig` (backend, near, SH degree, background; default one).
        max_dt: seconds; time-stamp association of ``est`` to the frames.
        downscale: score at 1/downscale of the frames' size, shrunk as the mapper shrinks its keyframes
            (``mapping.downscale``: the resolution the map was fitted at).
        fit_exposure: match each view's brightness with the least-squares gain and offset ``g C + b`` of the render
            over the static pixels before scoring (the map's colours are in its first keyframe's exposure, and the
            mapper models every other view's auto-exposure the same way, ``mapping.exposure``); False = raw render.

    Returns:
        :class:`MapViewScore` (PSNR/SSIM means over the frames that had a pose; NaN when none had).
    """
    cfg = render_cfg or RenderConfig()
    gmap = GaussianMap.import_ply(map_ply, device=device)
    has_masks = (Path(seq.path) / "dynamic_mask").is_dir()
    frames = [int(i) for i in frames]
    finite = est.subset(est.finite)
    stamps = np.asarray([seq.timestamps[i] for i in frames])
    i_f, i_e = associate(stamps, finite.timestamps, max_dt)
    pose_of = {frames[a]: finite.poses[b] for a, b in zip(i_f, i_e)}
    rows, missing = [], []
    for i in frames:
        if i not in pose_of:
            missing.append(i)
            continue
        frame = seq[i]
        h, w = frame.rgb.shape[:2]
        static = ~gt_dynamic_of_frame(seq, frame.name) if has_masks else np.ones((h, w), bool)
        rgb, _, stat = downscale_images(torch.from_numpy(frame.rgb).permute(2, 0, 1), torch.from_numpy(frame.depth),
                                        torch.from_numpy(static), downscale)
        intr = downscale_intrinsics(frame.intrinsics, downscale)
        T_cw = torch.as_tensor(np.linalg.inv(pose_of[i]), dtype=gmap.dtype, device=device)
        with torch.no_grad():
            ren = render_from_config(gmap, intr, T_cw, cfg).color.detach().cpu().double()
        tgt, stat = rgb.double(), stat.numpy()
        gain, offset = _fit_gain_offset(ren, tgt, stat) if fit_exposure else (1.0, 0.0)
        ren = (gain * ren + offset).clamp(0, 1)
        p, s = psnr_ssim(ren.permute(1, 2, 0).numpy(), tgt.permute(1, 2, 0).numpy(), stat)
        rows.append({"frame": i, "timestamp": float(frame.timestamp), "psnr": p, "ssim": s, "gain": gain,
                     "offset": offset})
    ok = [r for r in rows if math.isfinite(r["psnr"])]
    mean = (lambda k: float(np.mean([r[k] for r in ok])) if ok else float("nan"))
    return MapViewScore(mean("psnr"), mean("ssim"), len(ok), missing, rows)


def _fit_gain_offset(ren: torch.Tensor, tgt: torch.Tensor, static: np.ndarray) -> tuple[float, float]:
    """Least-squares ``(g, b)`` of ``tgt ~ g ren + b`` over the static pixels of ``[3, h, w]`` images (all channels)."""
    m = torch.from_numpy(static)
    x, y = ren[:, m].reshape(-1), tgt[:, m].reshape(-1)
    if x.numel() < 2 or float(x.var()) < 1e-12:
        return 1.0, 0.0
    g = float(((x - x.mean()) * (y - y.mean())).mean() / x.var(unbiased=False))
    return g, float(y.mean() - g * x.mean())

