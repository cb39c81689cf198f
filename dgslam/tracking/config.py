"""Config of fine (Gaussian-splatting) camera tracking (section ``tracking``), paper section 3.3."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass
class TrackingConfig:
    enabled: bool = True  # fine tracking against the map; false = coarse pose only
    iters: int = 20  # optimisation iterations per frame (paper: 20)
    opacity_threshold: float = 0.9  # tau_track: accumulated opacity above which a pixel is reliable (paper eq. 8; the paper gives no value)
    w_color: float = 0.5  # lambda_1 of paper eq. 9 (colour L1 term)
    w_depth: float = 1.0  # lambda_2 of paper eq. 9 (depth L1 term, metres)
    lr_translation: float = 0.001  # Adam step size of the translation part of the left twist, metres
    lr_rotation: float = 0.001  # Adam step size of the rotation part of the left twist, radians
    downscale: int = 1  # render at 1/downscale of the working resolution (speed)
    min_reliable_fraction: float = 0.1  # fewer reliable static pixels than this fraction of the image -> keep the coarse pose
    max_jump_translation: float = 0.05  # metres; refined pose further than this from the coarse pose -> failure, coarse pose kept
    max_jump_rotation: float = 0.05  # radians; refined rotation further than this from the coarse one -> failure, coarse pose kept
    keyframe_every: int = 5  # without the front end (frontend.enabled: false): every n-th frame is a keyframe (mapped); every frame is fine-tracked from a constant-velocity start
    outlier_depth_residual: float = 0.1  # metres; pixels whose rendered depth at the coarse pose differs from the sensor depth by more than this are left out of fine tracking (dynamic parts the motion mask missed, map holes); 0 = off
    depth_bias_correction: bool = True  # subtract the map's rendered-minus-sensor depth bias, measured at the last mapped keyframe (FineTracker.measure_depth_bias), from the rendered depth; false = the paper's raw depth term
    explode_factor: float = 4.0  # loss above this multiple of the starting loss (or non-finite) -> stop, failure logged
