"""Motion masks (paper section 3.2): depth-warp masks over a keyframe window fused with a semantic prior.

* :mod:`dgslam.masks.depth_warp`: eq. (6) per keyframe pair, the window logic of eq. (7).
* :mod:`dgslam.masks.fusion`: union with the semantic mask, dilation, the 1/8-resolution BA weights.
* :mod:`dgslam.masks.generator`: :class:`MotionMaskGenerator`, what the SLAM loop calls.
* :mod:`dgslam.masks.semantic`: semantic-prior providers.
"""
from dgslam.masks.depth_warp import WarpResult, depth_warp_mask  # noqa: F401
from dgslam.masks.fusion import dilate, fuse_masks  # noqa: F401
from dgslam.masks.generator import MaskResult, MotionMaskGenerator  # noqa: F401
