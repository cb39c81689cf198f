"""Config of mapping: map optimisation, adaptive adding and pruning (section ``mapping``), paper section 3.4."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Union


@dataclass
class MappingConfig:
    iters: int = 40  # optimisation iterations per keyframe (paper: 40)
    first_iters: int = 200  # optimisation iterations of the first keyframe (new Gaussians start at init_opacity and need more steps to become opaque)
    adaptive_iters: bool = True  # per-keyframe iterations: min_iters + (iters - min_iters) * min(1, novelty / novelty_full); false = always iters (the paper's)
    min_iters: int = 10  # adaptive_iters: iterations of a keyframe the map already covers
    novelty_full: float = 0.2  # adaptive_iters: novelty (static depth pixels' fraction with map opacity < add_opacity_threshold) from which a keyframe gets all iters
    frames_per_iter: int = 1  # window keyframes rendered per iteration (taken round-robin, the current keyframe first)
    window_overlap: int = 2  # earlier keyframes with the largest overlap added to the window (besides the current and last one)
    keyframes_in_memory: int = 100  # keyframes whose colour/depth stay in memory (most recently used; raised to what a mapping step touches); the rest go to disk; 0 = all
    overlap_samples: int = 400  # pixels sampled (grid) to measure keyframe overlap
    downscale: Union[int, Literal["auto"]] = 1  # map at 1/downscale of the working resolution (speed); auto = 2 on a CPU, 1 on CUDA (dgslam/slam/resolution.py)
    w_color: float = 0.9  # lambda_1 of paper eq. (12) (colour L1)
    w_ssim: float = 0.2  # lambda_2 of paper eq. (12) (1 - SSIM)
    w_depth: float = 0.1  # lambda_3 of paper eq. (12) (depth L1, metres)
    ssim_window: int = 11  # SSIM Gaussian window size, pixels
    ssim_sigma: float = 1.5  # SSIM Gaussian window standard deviation, pixels
    lr_means: float = 0.001  # Adam step size of the Gaussian centres, metres (3DGS: 1.6e-4 x scene extent, ~1e-3 for a room)
    lr_log_scales: float = 0.001  # Adam step size of the log standard deviations
    lr_quats: float = 0.001  # Adam step size of the (unnormalised) quaternions
    lr_opacity_logits: float = 0.05  # Adam step size of the opacity logits
    lr_sh_dc: float = 0.0025  # Adam step size of the degree-0 SH coefficients
    lr_sh_rest: float = 0.000125  # Adam step size of the degree 1..3 SH coefficients
    init_opacity: float = 0.1  # opacity of a new Gaussian (paper 3.4)
    init_knn: int = 3  # new Gaussians' scale = mean distance to this many nearest neighbours (paper 3.4)
    init_scale_factor: float = 0.5  # multiplies the kNN distance (1 = the paper's rule; 0.5 = std half the spacing: a thinner, more opaque surface)
    init_scale_min: float = 0.002  # metres; lower clamp of a new Gaussian's scale
    init_scale_max: float = 0.1  # metres; upper clamp of a new Gaussian's scale (isolated points)
    first_radius_factor: float = 0.5  # the first frame's insertion radius is multiplied by this (paper: halved)
    radius_min: float = 0.02  # metres; insertion radius where the colour gradient is high (dense in texture)
    radius_max: float = 0.06  # metres; insertion radius where the image is flat (sparse)
    grad_low: float = 0.01  # colour-gradient magnitude (grey levels per pixel, [0,1] scale) at or below which radius_max is used
    grad_high: float = 0.1  # colour-gradient magnitude at or above which radius_min is used
    add_enabled: bool = True  # adaptive adding at keyframes (false: only the first frame initialises the map)
    unseen_opacity: float = 0.01  # stage 1: pixels with accumulated opacity below this were never seen
    uniform_stride: int = 4  # stage 1: pixels between uniform samples over never-seen regions
    add_opacity_threshold: float = 0.5  # stage 2 o_th: under-fitting where accumulated opacity is below this
    add_depth_threshold: float = 0.05  # stage 2: under-fitting where |rendered - sensor depth| is above this, metres
    add_stride: int = 1  # stage 2: pixels between candidate under-fitting pixels
    max_gaussians: int = 300000  # cap on the map size; adding stops (with a warning) when it binds
    prune_enabled: bool = True  # both pruning stages (false: keep every Gaussian)
    prune_opacity: float = 0.005  # tau_alpha of paper eq. (13)
    prune_max_scale: float = 0.4  # tau_s1 of paper eq. (13), metres
    prune_axis_ratio: float = 36.0  # tau_s2 of paper eq. (13)
    prune_faded_opacity: float = 0.05  # opacity below which a Gaussian seen from the keyframe, prune_faded_age or more keyframes old, is removed (not in the paper); 0 = off
    prune_faded_age: int = 3  # keyframes a Gaussian is mapped before prune_faded_opacity applies to it (new ones start at init_opacity)
    recheck_delay: int = 2  # Gaussians added at keyframe k are rechecked at keyframe k + recheck_delay
    recheck_window: int = 4  # the recheck projects them into this many most recent keyframes
    recheck_min_observations: int = 2  # fewer consistent observations than this -> removed
    recheck_depth_tolerance: float = 0.05  # metres; |point z - keyframe depth| below this is a consistent observation
    recheck_depth_tolerance_quad: float = 0.0  # metres per metre^2; tolerance = recheck_depth_tolerance + this x depth^2 (depth noise grows with depth^2)
    recheck_unchecked_neutral: bool = False  # true = views that cannot check a point (masked, occluded, outside, no depth) count neither way; false = they count against
    exposure: bool = True  # per-keyframe affine brightness exp(a) C + b, from fine tracking's estimate, optimised with the map (first keyframe's fixed); false = none
    lr_exposure: float = 0.01  # Adam step size of the keyframes' exposure (a, b)
    trust: bool = True  # per-pixel trust weights on the L1 terms (dgslam.mapping.trust): keyframe blur vs the window, residual vs the same point's in other keyframes
    trust_sigma: float = 0.1  # trust: residual excess (intensity in [0, 1]) over the other views' median at which a pixel's weight halves (Cauchy)
    trust_blur_power: float = 1.0  # trust: a keyframe's weight is min(1, sharpness / window median) to this power (0 = no blur weight)
    trust_radius: int = 1  # trust: pixels; a distrusted pixel's neighbours within this radius take its weight (min filter; 0 = none)
