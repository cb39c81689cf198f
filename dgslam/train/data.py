"""Training clips: N frames of a sequence with ground-truth poses, depth and dynamic masks.

Sequences come from the project's synthetic generator (presets and seeds named in the config, generated once into
``cache_dir`` at ``size``; the generator's default sensor is the realistic one) and from any TUM-layout folder with
ground truth (static scenes: no dynamic pixels). A clip is ``clip_len`` frames ``gap`` apart (``gap`` drawn in
``[1, max_gap]``), or, with ``flow_max > 0``, a walk forward through the sequence as DROID samples its clips: each
next frame is drawn among the following ``max_gap`` frames whose mean camera-induced flow from the current one (over
the 1/8 grid's cell centres with sensor depth, working-resolution pixels) lies in ``[flow_min, flow_max]`` (the
nearest to that range when none does). The flow walk is what makes the clips move enough to learn correspondence
from: consecutive frames of the synthetic presets move by well under a grid cell, and a network trained on such clips
learns to predict no motion (measured: BENCHMARKS.md, "Why the first trained models predicted no motion"). Item
``k`` of a :class:`ClipDataset` is drawn by a generator seeded with ``(seed, k)``, so the same config gives the
same clips in the same order on any machine and with any number of DataLoader workers (the training step ``s``
reads item ``s``: resuming at step ``s`` continues the same stream).

The flow targets are computed from the clip (``dgslam/train/ground_truth.py``) by the training step.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np
import torch

from dgslam.data import load_sequence
from dgslam.data.cameras import camera_from_name
from dgslam.data.config import DataConfig
from dgslam.geometry.projective import cell_grid
from dgslam.geometry.se3 import se3_exp
from dgslam.masks.evaluate import read_gt_dynamic
from dgslam.train.ground_truth import grid_flow

log = logging.getLogger("dgslam.train")

Tensor = torch.Tensor


@dataclass
class TrainDataConfig:
    presets: list[str] = field(default_factory=lambda: ["walking_xyz", "crowd", "balloon", "moving_box"])  # synthetic presets (configs/synthetic/NAME.yaml)
    seeds: list[int] = field(default_factory=lambda: [0, 1])  # generator seeds of the training sequences
    val_seeds: list[int] = field(default_factory=lambda: [100])  # held-out seeds (never trained on): validation
    frames: int = 120  # frames generated per synthetic sequence
    size: list[int] = field(default_factory=lambda: [320, 240])  # [width, height] the sequences are generated at (multiples of 8)
    generator_overrides: list[str] = field(default_factory=list)  # generator key.sub=value for every sequence (e.g. sensor.depth_noise=0 for the ideal sensor)
    tum: list[str] = field(default_factory=list)  # TUM-layout folders with ground truth (static scenes) added to the training set
    tum_camera: str = ""  # their camera (fr1|fr2|fr3|FX,FY,CX,CY); "" = from the folder name
    clip_len: int = 7  # frames per clip (DROID: 7)
    max_gap: int = 3  # frames between consecutive clip frames, drawn in [1, max_gap] (with flow_max > 0: the farthest candidate)
    flow_min: float = 0.0  # with flow_max > 0: least mean induced flow (working-res px) between consecutive clip frames
    flow_max: float = 0.0  # most mean induced flow (working-res px) between consecutive clip frames; 0 = gap sampling
    start_near_truth: float = 0.0  # fraction of clips whose poses start at the perturbed ground truth (start_noise_*), not all at frame 0's pose (no motion known)
    start_noise_m: float = 0.02  # metres; per-axis standard deviation of a near-truth start's translation error (frames after the first)
    start_noise_deg: float = 1.0  # degrees; per-axis standard deviation of a near-truth start's rotation error
    cache_dir: str = "~/.cache/dgslam"  # where generated sequences are kept


@dataclass
class SeqEntry:
    """A loaded sequence with what training needs of it."""

    name: str
    seq: object  # dgslam.data.sequence.Sequence
    dynamic_dir: Optional[Path]  # <seq>/dynamic_mask, None for static scenes
    valid: np.ndarray  # [n] bool: the frame has a ground-truth pose


def _synthetic(cfg: TrainDataConfig, preset: str, seed: int):
    w, h = cfg.size
    if w % 8 or h % 8:
        raise ValueError(f"train data.size {cfg.size}: width and height must be multiples of 8")
    p = Path(preset)
    preset_path = str(p) if p.suffix in (".yaml", ".yml") else f"configs/synthetic/{preset}.yaml"
    root = Path(__file__).resolve().parents[2]
    if not Path(preset_path).is_absolute():
        preset_path = str(root / preset_path)
    if not Path(preset_path).is_file():
        raise FileNotFoundError(f"train data.presets: no preset {preset!r} ({preset_path})")
    dc = DataConfig(dataset="synthetic", synthetic_preset=preset_path, synthetic_seed=int(seed),
                    synthetic_frames=int(cfg.frames), synthetic_overrides=[f"sensor.width={w}", f"sensor.height={h}",
                                                                           *cfg.generator_overrides],
                    resize=None, cache_dir=cfg.cache_dir)
    return load_sequence(dc)


def _tum(cfg: TrainDataConfig, folder: str):
    cam = cfg.tum_camera or camera_from_name(Path(folder)) or ""
    dc = DataConfig(dataset="tum", root="/", sequence=str(Path(folder).resolve()), camera=cam, resize=list(cfg.size))
    return load_sequence(dc)


def load_sequences(cfg: TrainDataConfig, split: str = "train") -> list[SeqEntry]:
    """The sequences of ``split`` (``train``: presets x seeds + TUM folders; ``val``: presets x val_seeds)."""
    seeds = cfg.seeds if split == "train" else cfg.val_seeds
    overlap = set(cfg.seeds) & set(cfg.val_seeds)
    if overlap:
        raise ValueError(f"train data: seeds {sorted(overlap)} are both training and validation seeds")
    out: list[SeqEntry] = []
    for preset in cfg.presets:
        for s in seeds:
            seq = _synthetic(cfg, preset, s)
            dyn = Path(seq.path) / "dynamic_mask"
            out.append(SeqEntry(f"{Path(preset).stem}_s{s}", seq, dyn if dyn.is_dir() else None,
                                np.asarray(seq.ground_truth_valid())))
    if split == "train":
        for f in cfg.tum:
            seq = _tum(cfg, f)
            if seq.ground_truth is None:
                raise ValueError(f"train data.tum: {f} has no usable ground truth")
            out.append(SeqEntry(Path(f).name, seq, None, np.asarray(seq.ground_truth_valid())))
    if not out:
        raise ValueError(f"train data: no {split} sequences (presets {cfg.presets}, seeds {seeds})")
    return out


class ClipDataset(torch.utils.data.Dataset):
    """``length`` clips drawn deterministically from ``entries`` (see the module docstring).

    Item: ``images [N, 3, H, W]`` float32 in [0, 1], ``depths [N, H, W]`` metres (0 = none), ``poses [N, 4, 4]``
    float64 camera-to-world (ground truth), ``start_poses [N, 4, 4]`` where the unroll starts (:meth:`start`),
    ``dynamic [N, H, W]`` bool, ``intrinsics [4]`` (fx, fy, cx, cy),
    ``frames [N]`` sequence indices, ``sequence`` (index into ``entries``).
    """

    def __init__(self, entries: list[SeqEntry], clip_len: int, max_gap: int, length: int, seed: int = 0,
                 flow_min: float = 0.0, flow_max: float = 0.0, start_near_truth: float = 0.0,
                 start_noise_m: float = 0.02, start_noise_deg: float = 1.0):
        self.entries, self.clip_len, self.max_gap, self.length, self.seed = entries, clip_len, max_gap, length, seed
        self.start_near_truth, self.start_noise_m, self.start_noise_deg = start_near_truth, start_noise_m, start_noise_deg
        self.flow_min, self.flow_max = float(flow_min), float(flow_max)
        if self.flow_max > 0 and self.flow_min > self.flow_max:
            raise ValueError(f"train data: flow_min {flow_min} is above flow_max {flow_max}")
        for e in entries:
            if len(e.seq) < clip_len:
                raise ValueError(f"train data: {e.name} has {len(e.seq)} frames, fewer than clip_len {clip_len}")
        self.flows = [sequence_flow_table(e, max_gap) for e in entries] if self.flow_max > 0 else None

    def __len__(self) -> int:
        return self.length

    def draw(self, k: int) -> tuple[int, np.ndarray]:
        """(sequence index, frame indices) of item ``k``: frames with ground truth only."""
        rng = np.random.default_rng([self.seed, k])
        if self.flows is not None:
            return self._walk(rng, k)
        for _ in range(100):
            s = int(rng.integers(len(self.entries)))
            e = self.entries[s]
            gap = int(rng.integers(1, self.max_gap + 1))
            span = (self.clip_len - 1) * gap
            if span >= len(e.seq):
                gap = max(1, (len(e.seq) - 1) // max(1, self.clip_len - 1))
                span = (self.clip_len - 1) * gap
            start = int(rng.integers(0, len(e.seq) - span))
            ids = start + gap * np.arange(self.clip_len)
            if e.valid[ids].all():
                return s, ids
        raise ValueError(f"train data: no clip of {self.clip_len} frames with ground truth found (item {k})")

    def start(self, k: int, poses: Tensor) -> Tensor:
        """Camera-to-world poses ``[N, 4, 4]`` the unroll of item ``k`` starts from: every frame at frame 0's pose, or
        (a ``start_near_truth`` fraction of items) the ground truth with frames after the first perturbed by a
        random twist (``start_noise_m`` per axis, ``start_noise_deg`` per axis, in the camera frame). Its own
        generator, so the option leaves the clip stream unchanged."""
        rng = np.random.default_rng([self.seed, k, 1])
        if self.start_near_truth <= 0 or rng.random() >= self.start_near_truth:
            return poses[:1].repeat(len(poses), 1, 1)
        xi = np.concatenate([rng.normal(0.0, self.start_noise_m, (len(poses), 3)),
                             rng.normal(0.0, np.deg2rad(self.start_noise_deg), (len(poses), 3))], 1)
        xi[0] = 0.0
        return poses @ se3_exp(torch.from_numpy(xi))

    def _walk(self, rng: np.random.Generator, k: int) -> tuple[int, np.ndarray]:
        for _ in range(100):
            s = int(rng.integers(len(self.entries)))
            e, table = self.entries[s], self.flows[s]
            n = len(e.seq)
            start = int(rng.integers(0, n - self.clip_len + 1))
            if not e.valid[start]:
                continue
            ids = [start]
            while len(ids) < self.clip_len:
                row = table[ids[-1]]  # [max_gap] flow to the frames 1..max_gap ahead (nan: none or no pose)
                ok = np.isfinite(row)
                if not ok.any():
                    break
                inside = ok & (row >= self.flow_min) & (row <= self.flow_max)
                if inside.any():
                    g = int(rng.choice(np.flatnonzero(inside))) + 1
                else:  # none in range: the nearest to it
                    dist = np.where(ok, np.maximum(self.flow_min - row, row - self.flow_max), np.inf)
                    g = int(np.argmin(dist)) + 1
                ids.append(ids[-1] + g)
            if len(ids) == self.clip_len:
                return s, np.asarray(ids)
        raise ValueError(f"train data: no clip of {self.clip_len} frames with ground truth found (item {k})")

    def __getitem__(self, k: int) -> dict:
        s, ids = self.draw(int(k))
        e = self.entries[s]
        imgs, deps, dyns = [], [], []
        for i in ids:
            f = e.seq[int(i)]
            H, W = f.depth.shape
            H8, W8 = H - H % 8, W - W % 8
            imgs.append(torch.from_numpy(np.ascontiguousarray(f.rgb[:H8, :W8])).permute(2, 0, 1).float())
            deps.append(torch.from_numpy(np.ascontiguousarray(f.depth[:H8, :W8])).float())
            if e.dynamic_dir is not None:
                dyns.append(torch.from_numpy(read_gt_dynamic(Path(e.seq.path), f.name, (H, W))[:H8, :W8]))
            else:
                dyns.append(torch.zeros(H8, W8, dtype=torch.bool))
        intr = e.seq.intrinsics
        poses = torch.from_numpy(np.asarray(e.seq.ground_truth.poses)[ids]).double()
        return {"images": torch.stack(imgs), "depths": torch.stack(deps), "poses": poses,
                "start_poses": self.start(int(k), poses),
                "dynamic": torch.stack(dyns), "intrinsics": torch.tensor([intr.fx, intr.fy, intr.cx, intr.cy]),
                "frames": torch.from_numpy(ids), "sequence": s}


def sequence_flow_table(e: SeqEntry, max_gap: int, min_depth: float = 0.1) -> np.ndarray:
    """``[n, max_gap]`` mean camera-induced flow (working-res px) from frame ``i`` to ``i + g`` (column ``g - 1``) over
    frame i's 1/8-grid cell centres with sensor depth that land in front of camera ``i + g`` and inside its image
    (:func:`dgslam.train.ground_truth.grid_flow` with ground-truth poses, no occlusion test; moving objects counted as
    static: a sampling statistic, not a target); nan past the end, where a pose is missing or where no cell lands."""
    n = len(e.seq)
    poses = torch.from_numpy(np.asarray(e.seq.ground_truth.poses, dtype=np.float64))
    out = np.full((n, max_gap), np.nan)
    for i in range(n):
        js = np.arange(i + 1, min(n, i + max_gap + 1))
        js = js[e.valid[js]]
        if not e.valid[i] or js.size == 0:
            continue
        depth = torch.from_numpy(np.ascontiguousarray(e.seq[i].depth))
        coords, valid, _ = grid_flow(depth, poses[i], poses[js], e.seq.intrinsics, min_depth=min_depth)  # [G, h, w, .]
        flow = 8.0 * (coords - cell_grid(*coords.shape[1:3])).norm(dim=-1).double()
        cnt = valid.sum((1, 2))
        mean = torch.where(valid, flow, 0.0).sum((1, 2)) / cnt.clamp_min(1)
        out[i, js - i - 1] = torch.where(cnt > 0, mean, torch.nan).numpy()
    return out


class StepSampler(torch.utils.data.Sampler):
    """Item indices ``start, start + 1, ..., stop - 1``: training step ``s`` reads item ``s`` (resumable)."""

    def __init__(self, start: int, stop: int):
        self.start, self.stop = start, stop

    def __iter__(self):
        return iter(range(self.start, self.stop))

    def __len__(self) -> int:
        return max(0, self.stop - self.start)


def first_item(batch: list[dict]) -> dict:
    """DataLoader collate for one clip per step."""
    return batch[0]
