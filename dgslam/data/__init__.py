"""Dataset loading: TUM RGB-D, BONN RGB-D Dynamic, ScanNet and the synthetic generator's sequences.

Public API::

    from dgslam.data import load_sequence
    seq = load_sequence(cfg.data)      # Sequence: len, seq[i] -> Frame, iteration, .intrinsics,
    for frame in seq: ...              # .timestamps, .path, .ground_truth (GroundTruth or None)

Frames carry no pose; ground truth is ``seq.ground_truth``, for evaluation only.
"""
from dgslam.data.cameras import BONN_CAMERA, TUM_CAMERAS, CameraModel, camera_from_name, parse_camera_arg
from dgslam.data.errors import DatasetError
from dgslam.data.frame import Frame, GroundTruth
from dgslam.data.loader import load_sequence, sequence_path
from dgslam.data.scannet import ScanNetSequence
from dgslam.data.sequence import DatasetWarning, FrameRecord, Sequence
from dgslam.data.tum import BonnSequence, TUMSequence

__all__ = [
    "BONN_CAMERA", "TUM_CAMERAS", "CameraModel", "camera_from_name", "parse_camera_arg", "DatasetError",
    "DatasetWarning", "Frame", "GroundTruth", "load_sequence", "sequence_path", "Sequence", "FrameRecord",
    "TUMSequence", "BonnSequence", "ScanNetSequence",
]  # fmt: skip
