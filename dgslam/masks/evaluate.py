"""Scoring motion masks against ground-truth dynamic masks, and the picture grid (like the paper's Fig. 4).

Protocol (:func:`evaluate_sequence`): keyframes are every ``kf_stride``-th frame (0, s, 2s, ...);
keyframe k is warped into the previous ``min(masks.window, k)`` keyframes, as the SLAM loop does
with its window, and inherits their labels (``masks.propagate``). Keyframe 0 has no window and is not scored. For each scored keyframe three masks
are compared with ``<seq>/dynamic_mask/<frame>.png`` (255 = sees a moving object): ``semantic``
(the provider's prior alone), ``warp`` (the window-combined depth-warp mask alone) and ``fused``
(eq. (7), with ``masks.dilation``). Counts are pooled over all scored frames and taken over the
pixels with valid depth in the keyframe (the only pixels the SLAM loop uses):

    iou = TP / (TP + FP + FN),  precision = TP / (TP + FP),  recall = TP / (TP + FN),
    marked = (TP + FP) / valid pixels.

A ratio with a zero denominator (no ground-truth or no marked pixel) is NaN (null in JSON).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional, Sequence

import cv2
import numpy as np
import torch
from tqdm import tqdm

from dgslam.masks.config import MasksConfig
from dgslam.masks.generator import MotionMaskGenerator
from dgslam.masks.semantic.base import SemanticProvider
from dgslam.masks.semantic.files import read_mask_file

MASK_KINDS = ("semantic", "warp", "fused")


@dataclass
class MaskCounts:
    """Pixel counts pooled over frames."""

    tp: int = 0
    fp: int = 0
    fn: int = 0
    valid: int = 0
    frames: int = 0

    def add(self, pred: np.ndarray, gt: np.ndarray, valid: np.ndarray) -> None:
        """Add one frame: ``pred``, ``gt``, ``valid`` are ``[H, W]`` bool."""
        p, g = pred & valid, gt & valid
        self.tp += int((p & g).sum())
        self.fp += int((p & ~g).sum())
        self.fn += int((~p & g).sum())
        self.valid += int(valid.sum())
        self.frames += 1

    def metrics(self) -> dict:
        def ratio(a, b):
            return a / b if b > 0 else math.nan

        return {
            "iou": ratio(self.tp, self.tp + self.fp + self.fn),
            "precision": ratio(self.tp, self.tp + self.fp),
            "recall": ratio(self.tp, self.tp + self.fn),
            "marked": ratio(self.tp + self.fp, self.valid),
            "frames": self.frames,
        }


@dataclass
class GridSample:
    """One row of the picture grid: ``rgb [H, W, 3]`` in [0, 1], ``depth [H, W]`` metres, masks bool."""

    name: str
    rgb: np.ndarray
    depth: np.ndarray
    warp: np.ndarray
    semantic: np.ndarray
    fused: np.ndarray
    gt: np.ndarray


@dataclass
class SequenceScore:
    counts: dict[str, MaskCounts] = field(default_factory=lambda: {k: MaskCounts() for k in MASK_KINDS})
    samples: list[GridSample] = field(default_factory=list)


def read_gt_dynamic(seq_dir: Path, name: str, shape: tuple[int, int]) -> np.ndarray:
    """``<seq>/dynamic_mask/<name>.png`` -> ``[H, W]`` bool; errors name the file."""
    path = Path(seq_dir) / "dynamic_mask" / f"{name}.png"
    if not path.is_file():
        raise FileNotFoundError(f"ground-truth dynamic mask missing: {path}")
    m = read_mask_file(path, "binary")
    if m.shape != tuple(shape):
        raise ValueError(f"{path}: {m.shape[1]}x{m.shape[0]} but the frame is {shape[1]}x{shape[0]}")
    return m


def gt_dynamic_of_frame(seq, name: str) -> np.ndarray:
    """The ground-truth dynamic mask of frame ``name`` of ``seq`` (a :class:`dgslam.data.sequence.Sequence` whose folder
    has ``dynamic_mask/``) taken through the sequence's own undistortion, resize and crop (nearest neighbour), so it
    lies on the frame as loaded -> ``[H, W]`` bool."""
    native = seq.geometry.camera.intrinsics
    m = read_gt_dynamic(seq.path, name, (native.height, native.width)).astype(np.float32)
    _, out = dataclasses.replace(seq.geometry, depth_trunc=0.0).apply(np.zeros((*m.shape, 3), np.float32), m)
    return out > 0.5


def evaluate_sequence(
    seq,
    poses_c2w: np.ndarray,
    cfg: MasksConfig,
    provider: SemanticProvider,
    kf_stride: int,
    device: torch.device | str = "cpu",
    grid_frames: Sequence[int] = (),
    progress: bool = True,
    extra: Optional[Callable[[int, np.ndarray, object], None]] = None,
) -> SequenceScore:
    """Score the masks of every ``kf_stride``-th frame of ``seq`` (see the module docstring).

    Args:
        seq: a :class:`dgslam.data.sequence.Sequence` whose folder holds ``dynamic_mask/``.
        poses_c2w: ``[len(seq), 4, 4]`` camera-to-world poses to warp with (ground truth or estimated).
        cfg: the masks config.
        provider: the semantic prior.
        kf_stride: frames between keyframes.
        grid_frames: keyframe indices (frame numbers) to keep for the picture grid.
        extra: optional ``extra(frame_index, semantic_mask, frame)`` hook, called for every scored keyframe.
    """
    if kf_stride < 1:
        raise ValueError(f"kf_stride must be >= 1, got {kf_stride}")
    gen = MotionMaskGenerator(cfg, seq.intrinsics, device)
    score = SequenceScore()
    window: list[tuple[torch.Tensor, torch.Tensor]] = []
    keyframes = list(range(0, len(seq), kf_stride))
    for k in tqdm(keyframes, desc=f"masks {Path(seq.path).name}", disable=not progress):
        frame = seq[k]
        T = torch.as_tensor(poses_c2w[k], dtype=torch.float64)
        if not torch.isfinite(T).all():
            raise ValueError(f"{seq.path}: frame {k} ({frame.name}) has no pose to warp with")
        depth = torch.from_numpy(np.ascontiguousarray(frame.depth))
        sem = provider.mask(frame.name, frame.rgb, frame.depth.shape)
        res = gen.keyframe_mask(depth, T, window, sem)
        if window:
            gt = read_gt_dynamic(Path(seq.path), frame.name, frame.depth.shape)
            valid = frame.depth > 0
            masks = {"semantic": res.semantic.cpu().numpy(), "warp": res.warp.cpu().numpy(), "fused": res.fused.cpu().numpy()}
            for kind in MASK_KINDS:
                score.counts[kind].add(masks[kind], gt, valid)
            if extra is not None:
                extra(k, masks["semantic"], frame)
            if k in grid_frames:
                score.samples.append(GridSample(frame.name, frame.rgb, frame.depth, masks["warp"], masks["semantic"], masks["fused"], gt))
        window.append((depth.to(device), T, res.age))
        window = window[-cfg.window:]
    return score


# ----------------------------------------------------------------------------- picture grid
def _depth_image(depth: np.ndarray, dmax: float) -> np.ndarray:
    d = np.clip(depth / max(dmax, 1e-6), 0, 1)
    col = cv2.applyColorMap((255 * (1 - d)).astype(np.uint8), cv2.COLORMAP_TURBO)[:, :, ::-1]
    col[depth <= 0] = 0
    return col


def _mask_image(mask: np.ndarray, gt: Optional[np.ndarray] = None) -> np.ndarray:
    """White = marked. With ``gt``: white = correct, red = false alarm, blue = missed."""
    out = np.zeros(mask.shape + (3,), np.uint8)
    if gt is None:
        out[mask] = 255
        return out
    out[mask & gt] = 255
    out[mask & ~gt] = (230, 40, 40)
    out[~mask & gt] = (40, 90, 255)
    return out


def mask_grid(samples: Sequence[GridSample], scale: float = 0.5, titles: Optional[Sequence[str]] = None) -> np.ndarray:
    """Rows of (colour, depth, depth-warp mask, semantic mask, fused mask, ground truth), ``[H', W', 3]`` uint8 RGB.

    Mask columns: white = marked and dynamic in the ground truth, red = marked but static (false
    alarm), blue = dynamic but not marked (missed); the ground-truth column is plain white.
    """
    heads = ["colour", "depth", "depth-warp mask", "semantic mask", "fused mask", "ground truth"]
    rows = []
    for k, s in enumerate(samples):
        dmax = float(np.percentile(s.depth[s.depth > 0], 99)) if (s.depth > 0).any() else 1.0
        tiles = [
            (np.clip(s.rgb, 0, 1) * 255).astype(np.uint8),
            _depth_image(s.depth, dmax),
            _mask_image(s.warp, s.gt),
            _mask_image(s.semantic, s.gt),
            _mask_image(s.fused, s.gt),
            _mask_image(s.gt),
        ]
        tiles = [cv2.resize(t, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA) for t in tiles]
        pad = [np.pad(t, ((2, 2), (2, 2), (0, 0)), constant_values=128) for t in tiles]
        row = np.concatenate(pad, 1)
        label = titles[k] if titles else s.name
        cv2.putText(row, label, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 0), 1, cv2.LINE_AA)
        rows.append(row)
    if not rows:
        raise ValueError("mask_grid: no samples")
    width = rows[0].shape[1]
    tile_w = width // len(heads)
    header = np.full((24, width, 3), 255, np.uint8)
    for i, h in enumerate(heads):
        cv2.putText(header, h, (i * tile_w + 6, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([header] + rows, 0)
