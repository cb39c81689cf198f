"""The loaded sequence: a lazy list of :class:`Frame` records plus ground truth kept apart.

A loader (TUM, BONN, ScanNet) builds one :class:`FrameRecord` per associated colour/depth pair;
:class:`Sequence` selects ``start:end:stride``, reads images only when a frame is asked for, and
holds the ground truth (``Sequence.ground_truth``) for evaluation. The SLAM pipeline receives
frames (``for frame in seq``), which carry no pose.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Literal, Optional, Sequence as Seq

import cv2
import numpy as np

from dgslam.data.association import nearest
from dgslam.data.cameras import CameraModel
from dgslam.data.errors import DatasetError
from dgslam.data.frame import Frame, GroundTruth
from dgslam.data.images import FrameGeometry, read_depth, read_rgb
from dgslam.data.tum_format import poses_to_tq, tq_to_poses
from dgslam.geometry.camera import Intrinsics

OnBadFrame = Literal["error", "skip"]


class DatasetWarning(UserWarning):
    """A frame or pose skipped (``on_bad_frame="skip"``) or flagged invalid."""


@dataclass(frozen=True)
class FrameRecord:
    """Where one frame's images are: seconds, paths, colour stem, and the list-file lines it came from."""

    timestamp: float
    rgb_path: Path
    depth_path: Path
    name: str
    source: str = ""  # e.g. "rgb.txt:12, depth.txt:14" for error messages
    depth_timestamp: Optional[float] = None  # seconds; the depth image's own timestamp (None = the colour one)


def select(n: int, start: int, end: int, stride: int, what: str) -> range:
    """Indices ``start:end:stride`` of ``n`` frames (``end=-1``: to the end), checked."""
    if start < 0:
        raise DatasetError(f"{what}: start must be >= 0, got {start}")
    if stride < 1:
        raise DatasetError(f"{what}: stride must be >= 1, got {stride}")
    if end != -1 and end <= start:
        raise DatasetError(f"{what}: end ({end}) must be > start ({start}) or -1")
    stop = n if end == -1 else min(end, n)
    r = range(start, stop, stride)
    if len(r) == 0:
        raise DatasetError(f"{what}: no frames selected (start={start}, end={end}, stride={stride}, {n} frames available)")
    return r


def check_pose_matrix(M: Optional[Seq], name: str) -> Optional[np.ndarray]:
    """A 4 x 4 rigid transform given as nested lists (or None) -> ``[4, 4]`` float64, checked."""
    if M is None:
        return None
    A = np.asarray(M, dtype=np.float64)
    if A.shape != (4, 4):
        raise DatasetError(f"{name} must be a 4x4 matrix, got shape {A.shape}")
    R = A[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-4) or np.linalg.det(R) < 0 or not np.allclose(A[3], [0, 0, 0, 1]):
        raise DatasetError(f"{name} must be a rigid transform (orthonormal rotation, last row 0 0 0 1), got {A.tolist()}")
    return A


def slerp_poses(P0: np.ndarray, P1: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Interpolate poses ``[N, 4, 4]`` with weights ``w [N]`` in [0, 1]: translation linear, rotation slerp."""
    t0, q0 = poses_to_tq(P0)
    t1, q1 = poses_to_tq(P1)
    dot = np.sum(q0 * q1, -1)
    q1 = np.where(dot[:, None] < 0, -q1, q1)
    dot = np.abs(dot).clip(-1.0, 1.0)
    theta = np.arccos(dot)
    sin = np.sin(theta)
    small = sin < 1e-9
    a = np.where(small, 1 - w, np.sin((1 - w) * theta) / np.where(small, 1, sin))
    b = np.where(small, w, np.sin(w * theta) / np.where(small, 1, sin))
    q = a[:, None] * q0 + b[:, None] * q1
    t = (1 - w)[:, None] * t0 + w[:, None] * t1
    return tq_to_poses(t, q)


def associate_ground_truth(
    frame_times: np.ndarray,
    gt_times: np.ndarray,
    gt_poses: np.ndarray,
    max_dt: float,
    interpolate: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth pose for each frame time: nearest GT row within ``max_dt`` s, or (``interpolate``)
    the slerp between the bracketing rows when both are within ``max_dt`` of the frame.

    Returns:
        (poses ``[N, 4, 4]`` float64, NaN where none; valid ``[N]`` bool)
    """
    order = np.argsort(gt_times, kind="stable")
    gt_times, gt_poses = gt_times[order], gt_poses[order]
    n = len(frame_times)
    poses = np.full((n, 4, 4), np.nan)
    idx = nearest(frame_times, gt_times, max_dt)
    ok = idx >= 0
    poses[ok] = gt_poses[idx[ok]]
    if interpolate and len(gt_times) >= 2:
        j = np.searchsorted(gt_times, frame_times, side="right")
        inside = (j > 0) & (j < len(gt_times))
        j = np.clip(j, 1, len(gt_times) - 1)
        t0, t1 = gt_times[j - 1], gt_times[j]
        close = inside & (frame_times - t0 <= max_dt) & (t1 - frame_times <= max_dt)
        close &= np.all(np.isfinite(gt_poses[j - 1].reshape(-1, 16)), 1) & np.all(np.isfinite(gt_poses[j].reshape(-1, 16)), 1)
        if close.any():
            w = (frame_times[close] - t0[close]) / np.maximum(t1[close] - t0[close], 1e-12)
            poses[close] = slerp_poses(gt_poses[j[close] - 1], gt_poses[j[close]], w)
    valid = np.all(np.isfinite(poses.reshape(n, 16)), axis=1)
    return poses, valid


class Sequence:
    """A loaded RGB-D sequence (lazy image reading).

    Attributes:
        path: the sequence folder.
        intrinsics: intrinsics of the produced frames (after resize and crop).
        timestamps: ``[N]`` seconds of the selected frames.
        ground_truth: :class:`GroundTruth` with one row per selected frame (camera-to-world float64,
            ``valid`` False where no pose), or None when the sequence has no ground truth.

    ``len(seq)``, ``seq[i] -> Frame`` (raises :class:`DatasetError` for an unreadable frame) and
    ``for frame in seq`` (with ``on_bad_frame="skip"`` an unreadable frame is warned about and skipped).
    """

    def __init__(
        self,
        path: Path,
        records: list[FrameRecord],
        camera: CameraModel,
        depth_units_per_metre: float,
        *,
        start: int = 0,
        end: int = -1,
        stride: int = 1,
        resize: Optional[Seq[int]] = None,
        crop_edge: int = 0,
        depth_trunc: float = 0.0,
        undistort: bool = False,
        on_bad_frame: OnBadFrame = "error",
        resize_color_to_depth: bool = False,
    ):
        if on_bad_frame not in ("error", "skip"):
            raise DatasetError(f"on_bad_frame must be 'error' or 'skip', got {on_bad_frame!r}")
        self.path = Path(path)
        self.on_bad_frame = on_bad_frame
        self._depth_scale = float(depth_units_per_metre)
        self._resize_color_to_depth = resize_color_to_depth
        if resize is not None:
            resize = tuple(int(v) for v in resize)
            if len(resize) != 2:
                raise DatasetError(f"{self.path}: resize must be [width, height], got {list(resize)}")
        try:
            self.geometry = FrameGeometry(camera, undistort, resize, int(crop_edge), float(depth_trunc))
        except ValueError as e:
            raise DatasetError(f"{self.path}: {e}") from None
        if not records:
            raise DatasetError(f"{self.path}: no frames (empty colour/depth association)")
        self._all_records = records
        self._records = [records[i] for i in select(len(records), start, end, stride, str(self.path))]
        self.timestamps = np.asarray([r.timestamp for r in self._records], dtype=np.float64)
        self.ground_truth: Optional[GroundTruth] = None
        self.ground_truth_error: Optional[str] = None  # why a ground-truth file was not used (None: none given, or used)

    # ------------------------------------------------------------------ frames
    @property
    def intrinsics(self) -> Intrinsics:
        return self.geometry.intrinsics

    @property
    def records(self) -> list[FrameRecord]:
        """The selected frames' file records (no images read)."""
        return list(self._records)

    def __len__(self) -> int:
        return len(self._records)

    def __getitem__(self, i: int) -> Frame:
        if not -len(self) <= i < len(self):
            raise IndexError(f"frame {i} out of range for {len(self)} frames")
        i = i % len(self)
        rec = self._records[i]
        where = f"frame {i} (t={rec.timestamp:.6f}{', ' + rec.source if rec.source else ''})"
        try:
            rgb = read_rgb(rec.rgb_path)
            depth = read_depth(rec.depth_path, self._depth_scale)
        except DatasetError as e:
            raise DatasetError(f"{where}: {e}") from None
        native = self.geometry.camera.intrinsics
        if self._resize_color_to_depth and rgb.shape[:2] != depth.shape:
            rgb = cv2.resize(rgb, (depth.shape[1], depth.shape[0]), interpolation=cv2.INTER_AREA)
        if rgb.shape[:2] != depth.shape:
            raise DatasetError(
                f"{where}: colour {rgb.shape[1]}x{rgb.shape[0]} ({rec.rgb_path}) and depth "
                f"{depth.shape[1]}x{depth.shape[0]} ({rec.depth_path}) differ in size"
            )
        if depth.shape != (native.height, native.width):
            raise DatasetError(
                f"{where}: image size {depth.shape[1]}x{depth.shape[0]} ({rec.depth_path}) does not match the "
                f"calibration's {native.width}x{native.height}"
            )
        rgb, depth = self.geometry.apply(rgb, depth)
        return Frame(index=i, timestamp=rec.timestamp, rgb=rgb, depth=depth, intrinsics=self.intrinsics, name=rec.name,
                     depth_timestamp=rec.depth_timestamp)

    def __iter__(self) -> Iterator[Frame]:
        return self.frames_from(0)

    def frames_from(self, start: int) -> Iterator[Frame]:
        """The frames from sequence index ``start`` on, as ``for frame in seq`` gives them (a resumed run)."""
        for i in range(max(0, int(start)), len(self)):
            try:
                frame = self[i]
            except DatasetError as e:
                if self.on_bad_frame == "skip":
                    warnings.warn(f"skipping {e}", DatasetWarning, stacklevel=2)
                    continue
                raise
            yield frame

    def __repr__(self) -> str:
        i = self.intrinsics
        gt = "none" if self.ground_truth is None else f"{int(self.ground_truth_valid().sum())} poses"
        return f"{type(self).__name__}({str(self.path)!r}, {len(self)} frames, {i.width}x{i.height}, ground truth: {gt})"

    # ------------------------------------------------------------------ ground truth
    def ground_truth_valid(self) -> np.ndarray:
        """``[N]`` bool: which frames have a usable ground-truth pose (all False when there is none)."""
        gt = self.ground_truth
        if gt is None:
            return np.zeros(len(self), dtype=bool)
        if gt.valid is not None:
            return np.asarray(gt.valid, dtype=bool)
        return np.all(np.isfinite(gt.poses.reshape(len(gt.poses), -1)), axis=1)

    def _set_ground_truth(
        self,
        poses: np.ndarray,
        valid: np.ndarray,
        left: Optional[np.ndarray] = None,
        right: Optional[np.ndarray] = None,
    ) -> None:
        """Store per-frame poses ``[N, 4, 4]``, applying ``left @ T @ right`` where given."""
        poses = np.array(poses, dtype=np.float64)
        if left is not None:
            poses = left[None] @ poses
        if right is not None:
            poses = poses @ right[None]
        poses[~valid] = np.nan
        self.ground_truth = GroundTruth(timestamps=self.timestamps.copy(), poses=poses, valid=np.asarray(valid, bool))
