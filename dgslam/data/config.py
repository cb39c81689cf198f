"""Config of the dataset loaders (section ``data``)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Optional


@dataclass
class DataConfig:
    dataset: Literal["tum", "bonn", "scannet", "synthetic"] = "synthetic"  # loader: tum|bonn|scannet layouts, or synthetic (generated into cache_dir)
    root: str = "data"  # folder all dataset paths are relative to
    sequence: str = ""  # sequence folder, relative to root (absolute paths are kept)
    camera: str = ""  # tum only: fr1|fr2|fr3, or "" to take it from the sequence name
    undistort: bool = False  # tum fr1/fr2: undistort colour and depth with the camera's k1..k3, p1, p2
    start: int = 0  # first frame index (after association)
    end: int = -1  # one past the last frame index; -1 = to the end
    stride: int = 1  # take every stride-th frame
    resize: Optional[list[int]] = None  # [width, height] in pixels, intrinsics scaled; null = native
    crop_edge: int = 0  # pixels cut from every border (after resizing), intrinsics shifted
    depth_trunc: float = 0.0  # metres; depth beyond it is set invalid (0); 0 = no truncation
    max_dt: float = 0.02  # seconds; colour/depth association tolerance
    on_bad_frame: Literal["error", "skip"] = "error"  # unreadable/mis-sized frame: raise, or warn and skip
    synthetic_preset: str = "configs/synthetic/walking_xyz.yaml"  # synthetic only: generator preset
    synthetic_seed: int = 0  # synthetic only: generator seed
    synthetic_frames: int = -1  # synthetic only: frames to generate; -1 = the preset's count
    cache_dir: str = "~/.cache/dgslam"  # synthetic only: where generated sequences are kept
