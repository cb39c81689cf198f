"""Camera calibrations of the supported datasets and the ``--camera`` argument parser.

TUM RGB-D (Sturm et al., IROS 2012) publishes one calibration per Kinect (fr1, fr2, fr3) for
640 x 480 images; fr3 images are already undistorted. BONN RGB-D Dynamic (Palazzolo et al.,
IROS 2019) uses one ASUS Xtion with its own intrinsics. Depth PNGs of both store metres x 5000.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Union

from dgslam.geometry.camera import Intrinsics

TUM_DEPTH_SCALE = 5000.0  # TUM and BONN depth PNG units per metre
SCANNET_DEPTH_SCALE = 1000.0  # ScanNet depth PNG units per metre (millimetres)


@dataclass(frozen=True)
class CameraModel:
    """Pinhole intrinsics plus OpenCV distortion ``[k1, k2, p1, p2, k3]`` (all zero = none), and the colour rolling
    shutter's readout in ms (``data.readout_ms: auto`` takes it; 0 = global shutter or unknown)."""

    intrinsics: Intrinsics
    distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    readout_ms: float = 0.0

    @property
    def distorted(self) -> bool:
        return any(d != 0.0 for d in self.distortion)


# the Kinect v1 colour camera's rolling shutter (fr1, fr2): 27 ms paid on both fr1/rpy segments, every start
# (BENCHMARKS.md "Tracking the geometry"); fr2 has the same camera but is unmeasured here; fr3 and BONN: unknown, 0
KINECT_V1_READOUT_MS = 27.0

TUM_CAMERAS: dict[str, CameraModel] = {
    "fr1": CameraModel(Intrinsics(517.3, 516.5, 318.6, 255.3, 640, 480), (0.2624, -0.9531, -0.0054, 0.0026, 1.1633),
                       KINECT_V1_READOUT_MS),
    "fr2": CameraModel(Intrinsics(520.9, 521.0, 325.1, 249.7, 640, 480), (0.2312, -0.7849, -0.0033, -0.0001, 0.9172),
                       KINECT_V1_READOUT_MS),
    "fr3": CameraModel(Intrinsics(535.4, 539.2, 320.1, 247.6, 640, 480)),
}

BONN_CAMERA = CameraModel(Intrinsics(542.822841, 542.576870, 315.593520, 237.756098, 640, 480))

_NAME_PATTERNS = [(re.compile(rf"(?:^|[^a-z0-9])(?:fr|freiburg){k}(?![0-9])"), f"fr{k}") for k in (1, 2, 3)]


def camera_from_name(path_or_name: Union[str, Path]) -> Optional[str]:
    """``"fr1"|"fr2"|"fr3"`` from a TUM sequence name or path (``freiburg1``, ``fr2``, ...), else None.

    The last path component that names a camera wins, so ``data/fr1_copies/rgbd_dataset_freiburg3_x`` is fr3.

    Example::

        camera_from_name("data/rgbd_dataset_freiburg1_desk")  # "fr1"
    """
    parts = [p.lower() for p in Path(str(path_or_name)).parts]
    for part in reversed(parts):
        for pat, cam in _NAME_PATTERNS:
            if pat.search(part):
                return cam
    return None


def parse_camera_arg(s: str) -> Intrinsics:
    """``"fr1"|"fr2"|"fr3"|"FX,FY,CX,CY"|"FX,FY,CX,CY,W,H"`` -> :class:`Intrinsics` (pixels; 640 x 480 unless W,H given).

    The TUM names give the published calibration (distortion is not part of :class:`Intrinsics`;
    use ``TUM_CAMERAS[name]`` for it). Raises ValueError naming the argument otherwise.
    """
    key = s.strip().lower()
    if key in TUM_CAMERAS:
        return TUM_CAMERAS[key].intrinsics
    parts = [p for p in re.split(r"[,\s]+", key) if p]
    if len(parts) in (4, 6):
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            vals = []
        if vals and vals[0] > 0 and vals[1] > 0:
            w, h = (640, 480) if len(vals) == 4 else (int(vals[4]), int(vals[5]))
            if w > 0 and h > 0:
                return Intrinsics(vals[0], vals[1], vals[2], vals[3], w, h)
    raise ValueError(f"camera {s!r}: expected fr1, fr2, fr3, FX,FY,CX,CY or FX,FY,CX,CY,W,H (pixels, positive)")
