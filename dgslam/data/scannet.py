"""ScanNet scenes as exported by ScanNet's ``SensReader``.

Layout: ``color/<i>.jpg`` (1296 x 968), ``depth/<i>.png`` (640 x 480, 16-bit millimetres),
``pose/<i>.txt`` (4 x 4 camera-to-world, ``-inf``/NaN where ScanNet's tracking failed),
``intrinsic/intrinsic_depth.txt`` (4 x 4, the depth camera's K). Colour is resized to the depth
resolution and the frame uses the depth intrinsics (the resize's intrinsics scaling is the
depth calibration itself). Frames have no timestamps in the export: ``timestamp = i / fps``.
Non-finite poses are flagged (``ground_truth.valid`` False, NaN rows, one warning), never used.
"""
from __future__ import annotations

import re
import warnings
from pathlib import Path
from typing import Optional, Sequence as Seq, Union

import cv2
import numpy as np

from dgslam.data.cameras import SCANNET_DEPTH_SCALE, CameraModel
from dgslam.data.errors import DatasetError
from dgslam.data.sequence import DatasetWarning, FrameRecord, OnBadFrame, Sequence, check_pose_matrix
from dgslam.geometry.camera import Intrinsics

_NUM = re.compile(r"^(\d+)$")


def _numbered(folder: Path, suffix: str) -> dict[int, Path]:
    if not folder.is_dir():
        raise DatasetError(f"missing folder: {folder}")
    out = {}
    for p in folder.iterdir():
        m = _NUM.match(p.stem)
        if m and p.suffix.lower() == suffix:
            out[int(m.group(1))] = p
    return out


def read_matrix_file(path: Path, shape=(4, 4)) -> np.ndarray:
    """A whitespace-separated matrix file -> float64 array of ``shape``; DatasetError naming the file otherwise."""
    if not path.is_file():
        raise DatasetError(f"missing file: {path}")
    try:
        rows = [ln.split() for ln in path.read_text(encoding="utf-8", errors="replace").splitlines() if ln.strip()]
        A = np.array([[float(v) for v in r] for r in rows], dtype=np.float64)
    except ValueError as e:
        raise DatasetError(f"{path}: not a matrix of numbers ({e})") from None
    if A.shape != shape:
        raise DatasetError(f"{path}: expected a {shape[0]}x{shape[1]} matrix, got shape {A.shape}")
    return A


class ScanNetSequence(Sequence):
    """A ScanNet scene folder (see the module docstring).

    Args:
        path: the scene folder (``scene0000_00``).
        start, end, stride, resize, crop_edge, depth_trunc, on_bad_frame: as for :class:`TUMSequence`.
        fps: frames per second used to make timestamps (ScanNet records at 30 Hz).
        gt_transform_left, gt_transform_right: 4 x 4 rigid, ground truth = left @ T @ right.
        intrinsics: override of ``intrinsic/intrinsic_depth.txt``.
    """

    def __init__(
        self,
        path: Union[str, Path],
        start: int = 0,
        end: int = -1,
        stride: int = 1,
        resize: Optional[Seq[int]] = None,
        crop_edge: int = 0,
        depth_trunc: float = 0.0,
        on_bad_frame: OnBadFrame = "error",
        fps: float = 30.0,
        gt_transform_left: Optional[Seq] = None,
        gt_transform_right: Optional[Seq] = None,
        intrinsics: Optional[Intrinsics] = None,
    ):
        path = Path(path).expanduser()
        if not path.is_dir():
            raise DatasetError(f"missing sequence folder: {path}")
        if fps <= 0:
            raise DatasetError(f"{path}: fps must be > 0, got {fps}")
        color = _numbered(path / "color", ".jpg")
        depth = _numbered(path / "depth", ".png")
        poses = _numbered(path / "pose", ".txt")
        ids = sorted(set(color) & set(depth))
        lonely = sorted(set(color) ^ set(depth))
        if lonely:
            msg = f"{path}: {len(lonely)} frame ids have colour or depth but not both (first: {lonely[:5]})"
            if on_bad_frame == "error":
                raise DatasetError(msg)
            warnings.warn("skipping: " + msg, DatasetWarning, stacklevel=2)
        if not ids:
            raise DatasetError(f"{path}: empty association: no frame id with both color/<i>.jpg and depth/<i>.png")
        if intrinsics is None:
            K = read_matrix_file(path / "intrinsic" / "intrinsic_depth.txt")
            # intrinsic_depth.txt has no image size: take it from the first depth image.
            d0 = cv2.imread(str(depth[ids[0]]), cv2.IMREAD_UNCHANGED)
            if d0 is None or d0.ndim != 2:
                raise DatasetError(f"unreadable depth image: {depth[ids[0]]}")
            intrinsics = Intrinsics(K[0, 0], K[1, 1], K[0, 2], K[1, 2], d0.shape[1], d0.shape[0])
        records = [
            FrameRecord(i / fps, color[i], depth[i], str(i), f"color/{color[i].name}, depth/{depth[i].name}") for i in ids
        ]
        super().__init__(
            path, records, CameraModel(intrinsics), SCANNET_DEPTH_SCALE,
            start=start, end=end, stride=stride, resize=resize, crop_edge=crop_edge,
            depth_trunc=depth_trunc, on_bad_frame=on_bad_frame, resize_color_to_depth=True,
        )  # fmt: skip
        if poses:
            self._load_poses(poses, check_pose_matrix(gt_transform_left, "gt_transform_left"),
                             check_pose_matrix(gt_transform_right, "gt_transform_right"))  # fmt: skip

    def _load_poses(self, files: dict[int, Path], left, right) -> None:
        n = len(self)
        out = np.full((n, 4, 4), np.nan)
        valid = np.zeros(n, dtype=bool)
        bad, missing = [], []
        for k, rec in enumerate(self._records):
            p = files.get(int(rec.name))
            if p is None:
                missing.append(rec.name)
                continue
            T = read_matrix_file(p)
            if np.all(np.isfinite(T)):
                out[k], valid[k] = T, True
            else:
                bad.append(p.name)
        if bad:
            warnings.warn(
                f"{self.path}: {len(bad)} of {n} frames have non-finite poses (flagged invalid, excluded from "
                f"evaluation): pose/{', pose/'.join(bad[:5])}{' ...' if len(bad) > 5 else ''}", DatasetWarning, stacklevel=3,
            )  # fmt: skip
        if missing:
            warnings.warn(f"{self.path}: {len(missing)} frames have no pose file (flagged invalid), first ids {missing[:5]}",
                          DatasetWarning, stacklevel=3)  # fmt: skip
        self._set_ground_truth(out, valid, left, right)
