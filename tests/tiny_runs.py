"""Shared by the whole-pipeline tests (test_faults, test_tools): a tiny synthetic sequence as a TUM-layout folder and
the overrides that make a run on it take seconds."""
from __future__ import annotations

import shutil
from pathlib import Path

from dgslam.data import load_sequence
from dgslam.slam.run import load_run_config

CONFIG = "configs/synthetic_slam/walking_xyz.yaml"
TINY = [
    "data.resize=null",
    "mapping.iters=6",
    "mapping.min_iters=2",
    "mapping.first_iters=20",
    "frontend.filter_thresh=4.0",  # working-res pixels: at 160x120 the default admits too few keyframes
    "output.save_every=4",
    "output.mesh=false",
]


def make_sequence_folder(base: Path, frames: int, config: str = CONFIG) -> Path:
    """Generate ``frames`` frames of ``config``'s preset at 160x120 (cached under ``base``) and copy them to
    ``base/seq``, a folder of its own that tests may damage. Returns that folder."""
    cfg = load_run_config(config, TINY + [f"data.synthetic_frames={frames}",
                                          "data.synthetic_overrides=[sensor.width=160, sensor.height=120]",
                                          f"data.cache_dir={base / 'cache'}"])
    folder = base / "seq"
    shutil.copytree(load_sequence(cfg.data).path, folder)
    return folder


def tum_overrides(folder: Path, tiny: list[str], *extra: str) -> list[str]:
    """``tiny`` plus the overrides that read ``folder`` as a TUM sequence, plus ``extra``."""
    return [*tiny, "data.dataset=tum", "data.root=/", f"data.sequence={folder}", *extra]
