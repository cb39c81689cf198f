"""The DROID-SLAM network (encoders, correlation pyramid, ConvGRU update, GraphAgg) and its checkpoint loader."""
from dgslam.frontend.network.checkpoint import CheckpointError, convert_state_dict, load_droid_checkpoint, load_droid_state
from dgslam.frontend.network.corr import CorrPyramid, corr_lookup_reference
from dgslam.frontend.network.droid_net import DroidNet
from dgslam.frontend.network.update_module import UpdateModule, upsample_convex

__all__ = [
    "CheckpointError",
    "CorrPyramid",
    "DroidNet",
    "UpdateModule",
    "convert_state_dict",
    "corr_lookup_reference",
    "load_droid_checkpoint",
    "load_droid_state",
    "upsample_convex",
]
