"""Config of the DROID-style coarse tracker (section ``frontend``), paper section 3.3."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Optional


@dataclass
class ClassicalFlowConfig:
    preset: Literal["ultrafast", "fast", "medium"] = "medium"  # OpenCV DIS preset: ultrafast|fast|medium
    flow_scale: float = 1.0  # flow resolution relative to the working frame (8 * flow_scale must be an integer)
    motion_filter_scale: float = 0.5  # resolution of the motion-filter flow (mean_flow), relative to the working frame
    init_from_poses: bool = True  # start DIS from the flow the current poses/depths induce (false = zero flow)
    fb_sigma: float = 1.0  # working-res pixels; forward-backward error at which a pixel's weight falls to exp(-1)
    photo_sigma: float = 0.08  # intensity in [0, 1]; mean abs zero-mean block residual at which a cell's weight falls to exp(-1)
    depth_sigma: float = 0.05  # relative depth error vs the per-edge rigid depth fit at which weight falls to exp(-1); 0 = off
    depth_fit_iters: int = 4  # IRLS iterations of the per-edge rigid depth fit
    depth_fit_points: int = 4096  # about this many pixels (a regular subsample) enter the rigid depth fit
    texture_tau: float = 0.004  # intensity per pixel; rms gradient along an axis at which that axis' weight halves
    affine_ridge: float = 0.01  # ridge on the slopes of the per-cell affine flow fit (pixels^-2 per unit weight)
    reflow_cells: float = 1.0  # 1/8-grid px; recompute a cached pair when the induced coords' median distance exceeds this
    max_reflows: int = 1  # times a pair's flow may be recomputed from newer induced coords


@dataclass
class FrontendConfig:
    enabled: bool = True  # coarse tracking; false = constant-velocity initial poses
    weights: Optional[str] = None  # path to droid.pth; null = the weight-free classical flow
    classical: ClassicalFlowConfig = field(default_factory=ClassicalFlowConfig)  # the weight-free flow operator (dgslam.frontend.classical)
