"""Config of fine (Gaussian-splatting) camera tracking (section ``tracking``), paper section 3.3."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Union, Literal

from dgslam.mapping.tsdf import TSDFConfig


@dataclass
class TrackingConfig:
    enabled: bool = True  # fine tracking against the map; false = coarse pose only
    iters: int = 20  # adam solver: optimisation iterations per frame (paper: 20); gauss_newton uses gn_iters
    opacity_threshold: float = 0.9  # tau_track: accumulated opacity above which a pixel is reliable (paper eq. (9); the paper gives no value)
    w_color: float = 0.5  # lambda_1 of paper eq. (10) (colour L1 term)
    w_depth: float = 0.1  # lambda_2 of paper eq. (10) (depth L1 term, metres); the paper gives no value: its mapping depth weight
    lr_translation: float = 0.001  # adam solver: Adam step size of the translation part of the left twist, metres
    lr_rotation: float = 0.001  # adam solver: Adam step size of the rotation part of the left twist, radians
    downscale: Union[int, Literal["auto"]] = 1  # render at 1/downscale of the working resolution (speed); auto = 2 on a CPU, 1 on CUDA (dgslam/slam/resolution.py)
    min_reliable_fraction: float = 0.1  # fewer reliable static pixels than this fraction of the image -> keep the coarse pose
    max_jump_translation: float = 0.05  # metres; refined pose further than this from the coarse pose -> failure, coarse pose kept
    max_jump_rotation: float = 0.05  # radians; refined rotation further than this from the coarse one -> failure, coarse pose kept
    keyframe_every: int = 5  # without the front end: every n-th frame is a keyframe (mapped); every frame is fine-tracked from a constant-velocity start
    outlier_depth_residual: float = 0.1  # metres; fine tracking leaves out pixels whose rendered depth at the coarse pose differs more from the sensor's; 0 = off
    depth_bias_correction: bool = True  # subtract the map's rendered-minus-sensor depth bias, measured at the last mapped keyframe, from rendered depth; false = raw (paper)
    explode_factor: float = 4.0  # loss above this multiple of the starting loss (or non-finite) -> stop, failure logged
    solver: Literal["adam", "gauss_newton"] = "gauss_newton"  # adam = the paper's first-order steps (iters, lr_*); gauss_newton = Levenberg-Marquardt, same L1 cost, analytic render Jacobian
    gn_iters: int = 10  # gauss_newton: iterations (each renders once; rejected steps raise the damping)
    gn_damping: float = 0.001  # gauss_newton: starting Levenberg-Marquardt damping, relative to the diagonal
    gn_min_step: float = 1e-5  # gauss_newton: stop once an accepted step moves every twist component less than this (m / rad)
    gn_delta_color: float = 0.02  # gauss_newton: half-width of the quadratic core of the colour L1 (IRLS), intensity in [0, 1]
    gn_delta_depth: float = 0.01  # gauss_newton: half-width of the quadratic core of the depth L1 (IRLS), metres
    gn_alpha_min: float = 0.5  # gauss_newton: the Jacobian is used where the render's accumulated opacity (and its neighbours') exceeds this
    gn_edge_ratio: float = 0.05  # gauss_newton: a rendered depth step between neighbours above this fraction of the depth is an occlusion edge (no Jacobian there)
    exposure: bool = True  # gauss_newton: estimate the frame's affine brightness exp(a) C + b against the map (auto-exposure); false = none
    exposure_prior: float = 0.01  # gauss_newton: ridge weight pulling (a, b) towards their starting values (the last keyframe's)
    fusion: Literal["fine", "evidence"] = "evidence"  # evidence = coarse -> fine only as far as the keyframe's flow residual allows (fusion_flow_tolerance); fine = accepted fine pose wins (paper)
    fusion_steps: int = 4  # evidence: points tried on the geodesic coarse -> fine (t = 1, (n-1)/n, ..., 1/n; up to 2 renders each)
    fusion_flow_tolerance: float = 0.1  # evidence: the keyframe's weighted flow residual may rise by at most this fraction over its value at the coarse pose


@dataclass
class GeometryConfig:
    model: Literal["none", "keyframes", "tsdf", "gaussians"] = "none"  # point-to-plane model of keyframes: none; keyframes (their static depth); tsdf (mapping/tsdf.py); gaussians
    keyframes: int = 2  # model keyframes: how many of the last keyframes (at most masks.window) a new one is aligned to
    dof: Literal["translation", "full"] = "translation"  # translation = the translation only (the rotation stays the flow's and the map's); full = all six
    iters: int = 10  # Gauss-Newton iterations (each re-associates projectively)
    max_distance: float = 0.05  # metres; a point farther than this from its associated model vertex is left out
    delta: float = 0.01  # metres; half-width of the Huber core of the point-to-plane residual
    max_step: float = 0.05  # metres; no model normal across a step between neighbours longer than this (occlusion edges)
    prior_weight: float = 0.0  # > 0: the aligned pose is a prior of the front end's later BAs, information = this x the alignment's summed J^T W J (m^-2); 0 = their start only
    min_inliers: float = 0.2  # fewer associated points than this fraction of the pixels -> the pose before alignment is kept
    tsdf: TSDFConfig = field(default_factory=TSDFConfig)  # model tsdf: Open3D's voxel-block grid of the static scene
