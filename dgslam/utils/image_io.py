"""Atomic image files (OpenCV). Kept out of :mod:`dgslam.utils.io`, which needs only the standard library: the sweep
runner writes its files with it, and every Ray worker imports the runner."""
from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from dgslam.utils.io import write_bytes_atomic


def write_image_atomic(path: str | os.PathLike, image) -> None:
    """Write an image with OpenCV (format from the suffix; RGB ``[H, W, 3]`` arrays are converted to BGR)."""
    image = np.asarray(image)
    if image.ndim == 3 and image.shape[2] == 3:
        image = image[..., ::-1]
    path = Path(path)
    ok, buf = cv2.imencode(path.suffix, np.ascontiguousarray(image))
    if not ok:
        raise IOError(f"could not encode image {path}")
    write_bytes_atomic(path, buf.tobytes())
