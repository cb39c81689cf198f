"""Config of the dataset loaders (section ``data``)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Union, Literal, Optional


@dataclass
class DataConfig:
    dataset: Literal["tum", "bonn", "scannet", "synthetic"] = "synthetic"  # loader: tum|bonn|scannet layouts, or synthetic (generated into cache_dir)
    root: str = "data"  # folder all dataset paths are relative to
    sequence: str = ""  # sequence folder, relative to root (absolute paths are kept)
    camera: str = ""  # tum/synthetic: fr1|fr2|fr3 or "FX,FY,CX,CY[,W,H]" (pixels); "" = from manifest.json or the sequence name
    undistort: bool = True  # undistort colour (bilinear) and depth (nearest) by the camera's k1, k2, p1, p2, k3 where it has them (TUM fr1/fr2); false = use as pinhole
    readout_ms: Union[float, Literal["auto"]] = "auto"  # colour rolling shutter, ms first row to last (geometry/rolling_shutter.py); 0 = global; auto = manifest, camera, 0
    velocity_span: int = 4  # frames; the camera velocity of retime_depth and readout_ms is the motion over the last this many tracked frames (1 = the last two poses)
    retime_depth: bool = True  # move each depth image to its colour image's instant at constant camera velocity (dgslam.slam.retime); false = as if simultaneous
    start: int = 0  # first frame index (after association)
    end: int = -1  # one past the last frame index; -1 = to the end
    stride: int = 1  # take every stride-th frame
    resize: Union[list[int], Literal["auto"], None] = None  # [width, height] in pixels, intrinsics scaled; null = native; auto = 320x240 on a CPU, native on CUDA (dgslam/slam/resolution.py)
    crop_edge: int = 0  # pixels cut from every border (after resizing), intrinsics shifted
    depth_trunc: float = 0.0  # metres; depth beyond it is set invalid (0); 0 = no truncation
    max_dt: float = 0.02  # seconds; colour/depth association tolerance (TUM associate.py)
    gt_max_dt: float = 0.02  # seconds; a frame's ground truth is the nearest pose at most this far from it
    gt_interpolate: bool = False  # ground truth by slerp between the two poses around the frame instead of the nearest
    gt_transform_left: Optional[list[list[float]]] = None  # 4x4 rigid transform L, ground truth = L @ T_wc @ R; null = identity
    gt_transform_right: Optional[list[list[float]]] = None  # 4x4 rigid transform R (e.g. marker-to-camera), see gt_transform_left; null = identity
    scannet_fps: float = 30.0  # scannet only: frames per second, timestamp = frame id / fps (the export has none)
    on_bad_frame: Literal["error", "skip"] = "error"  # missing/unreadable/mis-sized frame or non-finite pose row: raise, or warn and skip
    synthetic_preset: str = "configs/synthetic/walking_xyz.yaml"  # synthetic only: generator preset
    synthetic_seed: int = 0  # synthetic only: generator seed
    synthetic_frames: int = -1  # synthetic only: frames to generate; -1 = the preset's count
    synthetic_overrides: list[str] = field(default_factory=list)  # synthetic only: generator overrides, key.sub=value
    cache_dir: str = "~/.cache/dgslam"  # synthetic only: where generated sequences are kept
    faults: list[str] = field(default_factory=list)  # injected faults (dgslam/data/faults.py): KIND:FIRST-LAST (KIND drop|blackout|black|zero_depth|cover), repeat:I:N, time_back:I; [] = none
