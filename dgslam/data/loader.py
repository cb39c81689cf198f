"""``load_sequence``: a :class:`DataConfig` -> the matching :class:`Sequence`."""
from __future__ import annotations

import os
from pathlib import Path

from dgslam.data.config import DataConfig
from dgslam.data.errors import DatasetError
from dgslam.data.faults import with_faults
from dgslam.data.scannet import ScanNetSequence
from dgslam.data.sequence import Sequence
from dgslam.data.synthetic import ensure_sequence
from dgslam.data.tum import BonnSequence, TUMSequence


def sequence_path(cfg: DataConfig) -> Path:
    """``data.root / data.sequence`` (an absolute ``sequence`` is kept; ``~`` expanded)."""
    if not cfg.sequence:
        raise DatasetError(f"data.sequence is empty (dataset={cfg.dataset!r}): name the sequence folder, relative to data.root")
    seq = Path(os.path.expanduser(cfg.sequence))
    return seq if seq.is_absolute() else Path(os.path.expanduser(cfg.root)) / seq


def load_sequence(cfg: DataConfig) -> Sequence:
    """The sequence ``cfg`` names, with ``data.faults`` applied (dgslam.data.faults)."""
    return with_faults(_load(cfg), list(cfg.faults))


def _load(cfg: DataConfig) -> Sequence:
    """Open the sequence ``cfg`` names (images are read lazily, frame by frame).

    ``dataset: synthetic`` generates (or reuses) a TUM-layout folder through
    ``dgslam.data.synthetic.ensure_sequence`` and reads it like TUM, with the intrinsics of its manifest.

    Raises:
        DatasetError: a missing folder or file, an empty association, bad options (names path / key).
    """
    common = dict(
        start=cfg.start, end=cfg.end, stride=cfg.stride, resize=cfg.resize, crop_edge=cfg.crop_edge,
        depth_trunc=cfg.depth_trunc, on_bad_frame=cfg.on_bad_frame,
        gt_transform_left=cfg.gt_transform_left, gt_transform_right=cfg.gt_transform_right,
    )  # fmt: skip
    tum_like = dict(max_dt=cfg.max_dt, gt_max_dt=cfg.gt_max_dt, gt_interpolate=cfg.gt_interpolate)
    if cfg.dataset == "tum":
        return TUMSequence(sequence_path(cfg), camera=cfg.camera or None, undistort=cfg.undistort, **tum_like, **common)
    if cfg.dataset == "bonn":
        return BonnSequence(sequence_path(cfg), undistort=cfg.undistort, **tum_like, **common)
    if cfg.dataset == "scannet":
        return ScanNetSequence(sequence_path(cfg), fps=cfg.scannet_fps, **common)
    if cfg.dataset == "synthetic":
        folder = ensure_sequence(
            preset=cfg.synthetic_preset,
            seed=cfg.synthetic_seed,
            num_frames=cfg.synthetic_frames,
            cache_dir=os.path.expanduser(cfg.cache_dir),
            overrides=list(cfg.synthetic_overrides),
        )
        return TUMSequence(Path(folder), camera=cfg.camera or None, undistort=cfg.undistort, **tum_like, **common)
    raise DatasetError(f"data.dataset={cfg.dataset!r}: expected tum, bonn, scannet or synthetic")
