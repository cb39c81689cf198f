"""Config of the DROID-style coarse tracker (section ``frontend``), paper section 3.3."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Optional


@dataclass
class ClassicalFlowConfig:
    preset: Literal["ultrafast", "fast", "medium"] = "medium"  # OpenCV DIS preset: ultrafast|fast|medium
    flow_scale: float = 1.0  # flow resolution relative to the working frame (8 * flow_scale must be an integer)
    motion_filter_scale: float = 0.5  # resolution of the motion-filter flow (mean_flow), relative to the working frame
    init_from_poses: bool = True  # start DIS from the flow the current poses/depths induce (pre-warp; false = from zero)
    init_smooth_cells: float = 1.0  # 1/8-grid cells; sigma of the Gaussian smoothing of the induced flow before the pre-warp; 0 = none
    fb_sigma: float = 1.0  # working-res pixels; forward-backward error at which a pixel's weight falls to exp(-1)
    photo_sigma: float = 0.08  # intensity in [0, 1]; mean abs zero-mean block residual at which a cell's weight falls to exp(-1)
    depth_sigma: float = 0.05  # relative depth error vs the per-edge rigid depth fit at which weight falls to exp(-1); 0 = off
    depth_fit_iters: int = 4  # IRLS iterations of the per-edge rigid depth fit
    depth_fit_points: int = 4096  # about this many pixels (a regular subsample) enter the rigid depth fit
    texture_tau: float = 0.004  # intensity per pixel; rms gradient along an axis at which that axis' weight halves
    affine_ridge: float = 0.01  # ridge on the slopes of the per-cell affine flow fit (pixels^-2 per unit weight)
    reflow_cells: float = 1.0  # 1/8-grid px; recompute a cached pair when the induced coords moved this far (median) from those its flow started from
    max_reflows: int = 1  # times a pair's flow may be recomputed from newer induced coords
    keep_retired: bool = True  # a retired pair keeps its cached flow while both frames stay in the operator: re-proposed, it is re-flowed only if stale; false = forget it
    retry_zero_below: float = 0.25  # mean cell weight in [0, 1] below which a pair is also flowed from zero motion (the better kept); 0 = never


@dataclass
class FrontendConfig:
    enabled: bool = True  # coarse tracking; false = constant-velocity initial poses
    weights: Optional[str] = None  # path to droid.pth; null = the weight-free classical flow
    classical: ClassicalFlowConfig = field(default_factory=ClassicalFlowConfig)  # the weight-free flow operator (dgslam.frontend.operators.classical)
    # --- motion filter and keyframes (DROID-SLAM's TUM settings as the start; its grid-pixel thresholds x 8 where in working-res px)
    filter_thresh: float = 12.0  # working-res pixels; a frame becomes a keyframe candidate when its mean flow to the last keyframe exceeds this
    filter_static: bool = True  # the motion filter's mean flow over the last keyframe's static cells only (movers admit no keyframes); false = every pixel (DROID)
    filter_min_static: float = 0.1  # filter_static: below this static fraction of the last keyframe's cells (the view filled by movers) every pixel counts again
    max_keyframe_gap: int = 10  # frames; a frame this many frames after the last keyframe is a keyframe candidate whatever its flow; 0 = flow only
    keyframe_thresh: float = 2.0  # 1/8-grid pixels; the second-newest keyframe is removed when its flow distance to the one before is below this
    beta: float = 0.3  # weight of the full flow vs the translation-only flow in the flow distance (DROID's beta)
    motion_model: Literal["constant_velocity", "static"] = "constant_velocity"  # initial pose of a new frame: extrapolate the last motion, or repeat the last pose
    # --- factor graph (edges of the sliding window)
    frontend_window: int = 25  # keyframes; proximity edges reach back this far
    frontend_radius: int = 2  # every new keyframe gets edges (both ways) to its frontend_radius + 1 predecessors
    frontend_nms: int = 1  # keyframes; non-maximum suppression radius around existing/chosen edges
    frontend_thresh: float = 6.0  # 1/8-grid pixels; proximity edges need a flow distance below this (DROID's TUM value 12 is too far for classical flow)
    proximity_sources: int = 5  # the newest keyframes that get proximity edges on each new keyframe
    max_factors: int = 48  # most active edges; the oldest are retired beyond it
    max_new_pairs: int = 4  # most pairs with no cached flow or live edge a new keyframe adds beyond its frontend_radius + 1 neighbours (nearest first); -1 = no bound
    max_age: int = 25  # updates; older active edges become inactive (frozen target/weight, still in BA)
    use_inactive: bool = True  # inactive edges within the window still enter the BA
    inactive_margin: int = 3  # keyframes; inactive edges enter the BA (and are kept) only while both frames are among the last frontend_window + this (DROID: 3)
    max_inactive: int = 96  # most inactive edges kept for the BA (the newest retired; the oldest dropped first); -1 = no bound (DROID)
    iters1: int = 2  # update+BA rounds for a new keyframe before the redundancy check (DROID: 4; the classical flow is cached per pair, so fewer suffice)
    iters2: int = 1  # further rounds when the keyframe is kept (DROID: 2)
    # --- dense bundle adjustment (dgslam.frontend.ba)
    ba_iters: int = 2  # Gauss-Newton steps per update round
    ba_lm: float = 1e-4  # relative LM damping on the pose diagonal
    ba_ep: float = 0.1  # absolute LM damping on the pose diagonal (grid px^2 per unit twist^2)
    ba_disp_damping: float = 1e-4  # added to the inverse-depth diagonal (with DROID's eta when the operator gives it)
    ba_fixed_poses: int = 1  # the oldest poses of every BA window are held fixed (the gauge)
    ba_huber: float = 1.0  # 1/8-grid pixels; residuals (target - induced) beyond this are down-weighted by Huber's rule before each BA (0 = off)
    depth_prior_weight: float = 1000.0  # alpha of the RGB-D prior alpha (1/D - d)^2 on inverse depth (1/m), relative to squared 1/8-grid pixel residuals
    depth_cell_min_valid: float = 0.5  # a grid cell gets a sensor-depth prior when at least this fraction of its pixels has depth
    depth_cell_max_spread: float = 0.1  # ... and its pixels' inverse depths spread by at most this fraction of their mean
    min_depth: float = 0.1  # metres; points closer to a camera are not valid correspondences
    min_disp: float = 1e-3  # 1/m; inverse depths are clamped to at least this (1 km)
    # --- motion masks in the BA (paper eq. (8), Sigma_ij * M)
    mask_min_static: float = 0.5  # a cell whose static fraction is below this gets weight 0 (else its fraction)
    mask_erode_cells: int = 0  # grow dynamic regions by this many cells before weighting
    mask_target_frame: bool = True  # also weight by the target frame's mask where the cell lands (occlusion by movers)
    # --- non-keyframes (trajectory filler) and the final global BA
    refill: bool = True  # re-place each non-keyframe against its keyframe's final pose and mask after the run (DROID-SLAM's trajectory filler); false = keep online
    filler_rounds: int = 1  # update + pose-only BA rounds placing a non-keyframe against its keyframe
    filler_ba_iters: int = 3  # Gauss-Newton steps per filler round
    init_keyframes: int = 0  # start-up: while there are 3 to this many keyframes, each new one ends with the global BA's rounds over all (first fixed); 0 = off
    global_ba: bool = False  # at the end of the run, a BA over all keyframes before the trajectory filler
    global_ba_rounds: int = 4  # update+BA rounds of the global BA
    global_ba_thresh: float = 20.0  # 1/8-grid pixels; proximity edges of the global BA (DROID's backend_thresh on TUM)
    global_ba_radius: int = 2  # neighbour edges of the global BA
    global_ba_nms: int = 3  # non-maximum suppression radius of the global BA (DROID's backend_nms)
    global_ba_factors_per_keyframe: int = 16  # edge budget of the global BA per keyframe
