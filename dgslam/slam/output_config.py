"""Config of what a run writes (section ``output``)."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass
class OutputConfig:
    dir: str = "output/run"  # output folder; scripts' --out overrides it
    save_every: int = 20  # frames between periodic writes of the trajectory so far (crash safety)
    checkpoint_every: int = 1  # keyframes between checkpoints (RUN_DIR/checkpoint/, for --resume; removed when the run ends); 0 = none (Ctrl-C still writes one)
    mesh: bool = True  # fuse a mesh from rendered depth/colour at the keyframe poses (Open3D TSDF)
    mesh_voxel: float = 0.02  # TSDF voxel size, metres
    mesh_trunc: float = 0.08  # TSDF truncation distance, metres
    mesh_depth_max: float = 6.0  # rendered depth beyond this is not fused, metres
    mesh_min_opacity: float = 0.5  # rendered pixels with accumulated opacity below this are not fused
    mesh_max_depth_std: float = 0.2  # metres; rendered pixels whose blended Gaussians' depths spread more than this (std; silhouettes) are not fused; 0 = off
    keyframe_images: int = -1  # keyframes whose render/input/mask PNGs are written (evenly spread); -1 = all
    preview_images: int = 4  # side-by-side previews (render | input | mask) of this many keyframes
    log_level: str = "INFO"  # log file verbosity (DEBUG, INFO, WARNING)
