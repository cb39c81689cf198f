"""Config of the motion masks (section ``masks``), paper section 3.2."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal


@dataclass
class SemanticConfig:
    provider: Literal["none", "auto", "precomputed", "synthetic", "mediapipe"] = "none"  # semantic prior; auto = precomputed if its folder exists, else mediapipe if set up, else none
    folder: str = "semantic_mask"  # precomputed: folder of label maps, relative to the sequence folder (absolute paths are kept)
    format: Literal["labels", "binary"] = "binary"  # precomputed: label ids per pixel (PNG 8/16-bit or .npy), or binary masks (> 127 = dynamic)
    dynamic_labels: list[int] = field(default_factory=lambda: [12])  # format=labels: label ids that are dynamic (ADE20K 0-based: person = 12)
    missing: Literal["error", "warn"] = "error"  # a frame with no mask file: raise, or warn and use an empty mask
    mediapipe_model: str = "~/.cache/dgslam/models/mediapipe/selfie_segmentation.tflite"  # mediapipe: .tflite model file (scripts/setup_mediapipe.sh extracts it)
    mediapipe_threshold: float = 0.5  # mediapipe: person probability above which a pixel is dynamic, in [0, 1]


@dataclass
class MasksConfig:
    use_depth_warp: bool = True  # depth-warp masks between keyframes (paper eq. (6))
    use_semantic: bool = True  # unite with the semantic prior (paper eq. (7))
    window: int = 4  # N: the last N keyframes the current keyframe is warped into (paper: 4)
    residual: Literal["absolute", "relative"] = "absolute"  # depth residual r = D_j(p_ij) - z_ij in metres (absolute), or r / z_ij (relative)
    e_th: float = 0.6  # metres; threshold on the absolute residual (paper: 0.6, metric depth as in the official code)
    e_th_relative: float = 0.1  # dimensionless fraction of the warped depth z_ij; threshold on the relative residual
    foreground_only: bool = True  # mark only positive residuals (the pixel's point lies in front of what keyframe j sees)
    combine: Literal["any", "all", "majority"] = "any"  # window logic: dynamic if any / all / more than half of the voting keyframes say so (any = paper eq. (7), intersection of static masks)
    sampling: Literal["nearest", "bilinear"] = "nearest"  # how D_j is read at the warped pixel; bilinear uses only valid neighbours
    search_radius: int = 1  # pixels; D_j is read at every offset within this radius and the smallest |residual| is kept (0 = the warped pixel only)
    segment_fill: bool = True  # grow the warp mask over depth-continuous segments it mostly covers (our addition, dgslam/masks/segments.py); false = the paper's mask
    segment_jump: float = 0.03  # dimensionless; neighbours whose depths differ by more than this fraction belong to different segments
    segment_concave: float = 0.3  # in [0, 2]; also cut segments at folds towards the camera, where (t_r - t_l) . v of unit tangents exceeds this; 0 = depth jumps only
    segment_baseline: int = 5  # pixels; tangent length of the fold test (segment_concave)
    segment_fraction: float = 0.3  # dimensionless in (0, 1]; a segment is filled when this fraction of its voted pixels is marked
    propagate: bool = True  # carry window keyframes' dynamic labels onto keyframe i's surfaces still in place (ours: dgslam/masks/propagate.py); false = paper's mask
    propagate_tolerance: float = 0.06  # dimensionless fraction of the warped depth; |D_j - z_ij| within it counts as the same surface
    propagate_max_age: int = 8  # keyframes; a carried label lives at most this many keyframes past its last direct evidence
    refresh_previous: bool = True  # a new keyframe re-judges the last `window` keyframes as their later associated keyframe (masks only grow); false = final when made
    dilation: int = 0  # pixels; radius of the square dilation of the fused mask (full resolution)
    semantic: SemanticConfig = field(default_factory=SemanticConfig)  # the semantic prior M_sg
