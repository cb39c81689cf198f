"""Config of the motion masks (section ``masks``), paper section 3.2."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal


@dataclass
class SemanticConfig:
    provider: Literal["none", "precomputed", "synthetic", "mediapipe"] = "none"  # semantic prior source: none|precomputed (label maps)|synthetic (generator)|mediapipe
    folder: str = "semantic_mask"  # precomputed: folder of label maps, relative to the sequence folder
    format: Literal["labels", "binary"] = "binary"  # precomputed: label ids per pixel, or 0/255 binary masks
    dynamic_labels: list[int] = field(default_factory=lambda: [12])  # label ids that are dynamic (ADE20K 0-based: person = 12)
    missing: Literal["error", "warn"] = "error"  # a frame with no mask file: raise, or warn and use an empty mask


@dataclass
class MasksConfig:
    use_depth_warp: bool = True  # depth-warp masks between keyframes (paper eq. 5)
    use_semantic: bool = True  # unite with the semantic prior (paper eq. 6)
    window: int = 4  # N: keyframes in the sliding window the warp masks are intersected over
    e_th: float = 0.6  # depth residual threshold; metres for residual=absolute, fraction of depth for relative
    residual: Literal["absolute", "relative"] = "absolute"  # how the depth residual is measured
    foreground_only: bool = True  # mark only positive residuals (object in front of the static scene)
    dilation: int = 0  # pixels; dilation of the fused mask (full resolution)
    semantic: SemanticConfig = field(default_factory=SemanticConfig)  # the semantic prior M_sg
