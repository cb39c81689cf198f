"""TUM RGB-D and BONN RGB-D Dynamic sequences (the same folder layout).

Layout: ``rgb.txt``, ``depth.txt`` (``timestamp file`` per line), ``groundtruth.txt`` (TUM trajectory
format, camera-to-world), ``rgb/*.png`` (8-bit), ``depth/*.png`` (16-bit, metres x 5000, 0 = none).
Colour and depth are associated as the benchmark's ``associate.py`` does (nearest timestamps within
``max_dt``, greedy by smallest difference, each used once, sorted by time); each loaded frame then
gets the nearest ground-truth pose within ``gt_max_dt`` (or the slerp of the two around it with
``gt_interpolate``).

BONN ground truth. BONN's ``groundtruth.txt`` gives the pose of the tracked marker body in the motion
capture frame, not of the optical centre. The dataset's evaluation maps an estimate that starts at the
identity into that frame by ``T_g = T_ros @ T_0 @ inv(T_ros) @ T_m`` (``T_0`` the first ground-truth
pose; ``BONN_T_ROS``, ``BONN_T_M`` below, as public evaluation scripts for the dataset reproduce them;
we could not read the dataset page itself, so this is an assumption). ``T_g`` acts on the LEFT of the
trajectory, and aligned ATE/RPE do not change under a left rigid transform. As published, ``T_m``'s
3 x 3 block is a rotation times about 1.059 (a similarity, not a rigid transform), which would rescale
an estimate; we do not apply it. This loader therefore returns the file's poses unchanged by default,
which gives the numbers of evaluating against ``groundtruth.txt`` with ``evo_ape -a``.
``gt_transform_left`` / ``gt_transform_right`` (4 x 4 rigid; config keys ``data.gt_transform_left`` /
``data.gt_transform_right``) apply ``left @ T @ right`` to every pose, for a user with a
marker-to-camera calibration (right) or another world frame (left).
"""
from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Literal, Optional, Sequence as Seq, Union

import numpy as np

from dgslam.data.association import associate, read_list_file
from dgslam.data.cameras import BONN_CAMERA, TUM_CAMERAS, TUM_DEPTH_SCALE, CameraModel, camera_from_name, parse_camera_arg
from dgslam.data.errors import DatasetError
from dgslam.data.sequence import (
    DatasetWarning,
    FrameRecord,
    OnBadFrame,
    Sequence,
    associate_ground_truth,
    check_pose_matrix,
)
from dgslam.data.tum_format import read_tum_poses
from dgslam.geometry.camera import Intrinsics

# The BONN evaluation's transforms (see the module docstring): axis change and marker/alignment matrix.
BONN_T_ROS = np.array([[-1.0, 0, 0, 0], [0, 0, 1, 0], [0, 1, 0, 0], [0, 0, 0, 1]])
BONN_T_M = np.array(
    [
        [1.0157, 0.1828, -0.2389, 0.0113],
        [0.0009, -0.8431, -0.6413, -0.0098],
        [-0.3009, 0.6147, -0.8085, 0.0111],
        [0.0, 0.0, 0.0, 1.0],
    ]
)

MANIFEST = "manifest.json"


def manifest_readout_ms(folder: Path) -> Optional[float]:
    """The colour rolling shutter's readout (ms) of ``folder/manifest.json`` (``sensor.values_used.readout_ms``, or
    ``sensor.readout_ms`` in older manifests; written by the synthetic generator for its realistic sensor), or None
    (no manifest, the ideal sensor, no such key)."""
    p = Path(folder) / MANIFEST
    try:
        data = json.loads(p.read_text(encoding="utf-8")) if p.is_file() else None
    except (OSError, json.JSONDecodeError) as e:
        raise DatasetError(f"{p}: not readable JSON: {e}") from None
    sensor = data.get("sensor") if isinstance(data, dict) else None
    if not isinstance(sensor, dict) or sensor.get("profile", "realistic") != "realistic":
        return None
    used = sensor.get("values_used")  # the generator's layout since 1.3; before it, the values sat in sensor itself
    value = used.get("readout_ms") if isinstance(used, dict) else sensor.get("readout_ms")
    try:
        return None if value is None else float(value)
    except (TypeError, ValueError):
        raise DatasetError(f"{p}: key 'sensor.readout_ms' must be a number of ms; got {value!r}") from None


def manifest_intrinsics(folder: Path) -> Optional[Intrinsics]:
    """Intrinsics from ``folder/manifest.json`` (key ``intrinsics``: fx, fy, cx, cy, width, height), or None."""
    p = Path(folder) / MANIFEST
    if not p.is_file():
        return None
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as e:
        raise DatasetError(f"{p}: not readable JSON: {e}") from None
    k = data.get("intrinsics") if isinstance(data, dict) else None
    if k is None:
        return None
    try:
        return Intrinsics(float(k["fx"]), float(k["fy"]), float(k["cx"]), float(k["cy"]), int(k["width"]), int(k["height"]))
    except (KeyError, TypeError, ValueError) as e:
        raise DatasetError(f"{p}: key 'intrinsics' must hold fx, fy, cx, cy, width, height; got {k!r} ({e})") from None


def _resolve_camera(path: Path, intrinsics, camera: Optional[str]) -> CameraModel:
    """Explicit intrinsics > ``camera`` name > manifest.json > camera name in the path."""
    if isinstance(intrinsics, CameraModel):
        return intrinsics
    if isinstance(intrinsics, Intrinsics):
        return CameraModel(intrinsics)
    if intrinsics is not None:
        raise DatasetError(f"{path}: intrinsics must be an Intrinsics or CameraModel, got {type(intrinsics).__name__}")
    if camera:
        key = camera.strip().lower()
        if key in TUM_CAMERAS:
            return TUM_CAMERAS[key]
        try:
            return CameraModel(parse_camera_arg(camera))
        except ValueError as e:
            raise DatasetError(f"{path}: {e}") from None
    m = manifest_intrinsics(path)
    if m is not None:
        return CameraModel(m)
    name = camera_from_name(path)
    if name is not None:
        return TUM_CAMERAS[name]
    raise DatasetError(
        f"{path}: cannot tell the camera: give camera='fr1'|'fr2'|'fr3' (data.camera), explicit intrinsics, "
        f"or a {MANIFEST} with 'intrinsics'"
    )


class TUMSequence(Sequence):
    """A TUM-layout RGB-D sequence.

    Args:
        path: the sequence folder (holding rgb.txt, depth.txt, optionally groundtruth.txt).
        intrinsics: Intrinsics or CameraModel; None = from ``camera``, manifest.json, or the folder name.
        camera: ``"fr1"|"fr2"|"fr3"`` (TUM calibrations, with distortion for fr1/fr2), or
            ``"FX,FY,CX,CY[,W,H]"`` (see :func:`~dgslam.data.cameras.parse_camera_arg`).
        start, end, stride: frame selection after association (``end=-1``: to the end).
        resize: ``(width, height)`` pixels, intrinsics scaled. crop_edge: pixels cut per border.
        depth_trunc: metres, 0 = none. max_dt: seconds, colour/depth association tolerance.
        undistort: undistort colour (bilinear) and depth (nearest) with the camera's distortion.
        on_bad_frame: ``"error"`` raises; ``"skip"`` warns and drops a missing/unreadable frame.
        gt_max_dt: seconds; a frame's ground truth is the nearest pose at most this far away.
        gt_interpolate: slerp between the two poses around the frame instead of the nearest.
        gt_transform_left, gt_transform_right: 4 x 4 rigid transforms, ground truth = left @ T @ right.

    Example::

        seq = TUMSequence("data/rgbd_dataset_freiburg1_rpy", stride=2)
        for frame in seq: ...          # Frame records, no pose
        seq.ground_truth.poses         # [N, 4, 4] camera-to-world, for evaluation
    """

    depth_units_per_metre = TUM_DEPTH_SCALE

    def __init__(
        self,
        path: Union[str, Path],
        intrinsics: Union[Intrinsics, CameraModel, None] = None,
        camera: Optional[str] = None,
        start: int = 0,
        end: int = -1,
        stride: int = 1,
        resize: Optional[Seq[int]] = None,
        crop_edge: int = 0,
        depth_trunc: float = 0.0,
        max_dt: float = 0.02,
        undistort: bool = False,
        on_bad_frame: OnBadFrame = "error",
        gt_max_dt: float = 0.02,
        gt_interpolate: bool = False,
        gt_transform_left: Optional[Seq] = None,
        gt_transform_right: Optional[Seq] = None,
    ):
        path = Path(path).expanduser()
        if not path.is_dir():
            raise DatasetError(f"missing sequence folder: {path}")
        if max_dt <= 0:
            raise DatasetError(f"{path}: max_dt must be > 0 seconds, got {max_dt}")
        cam = self._camera(path, intrinsics, camera)
        if undistort and not cam.distorted:
            undistort = False  # fr3, BONN, synthetic: images are already undistorted
        records = self._associate(path, max_dt, on_bad_frame)
        super().__init__(
            path, records, cam, self.depth_units_per_metre,
            start=start, end=end, stride=stride, resize=resize, crop_edge=crop_edge,
            depth_trunc=depth_trunc, undistort=undistort, on_bad_frame=on_bad_frame,
        )  # fmt: skip
        left = check_pose_matrix(gt_transform_left, "gt_transform_left")
        right = check_pose_matrix(gt_transform_right, "gt_transform_right")
        self._load_ground_truth(path / "groundtruth.txt", gt_max_dt, gt_interpolate, on_bad_frame, left, right)

    def _camera(self, path: Path, intrinsics, camera) -> CameraModel:
        return _resolve_camera(path, intrinsics, camera)

    @staticmethod
    def _associate(path: Path, max_dt: float, on_bad_frame: str) -> list[FrameRecord]:
        rgb = read_list_file(path / "rgb.txt")
        depth = read_list_file(path / "depth.txt")
        ia, ib = associate(np.array([e.timestamp for e in rgb]), np.array([e.timestamp for e in depth]), max_dt)
        if len(ia) == 0:
            raise DatasetError(
                f"{path}: empty association: no colour/depth timestamps within {max_dt} s "
                f"({len(rgb)} in rgb.txt, {len(depth)} in depth.txt)"
            )
        records, missing = [], []
        for i, j in zip(ia, ib):
            r, d = rgb[i], depth[j]
            rp, dp = path / r.fields[0], path / d.fields[0]
            src = f"rgb.txt:{r.line}, depth.txt:{d.line}"
            for p, what in ((rp, "colour"), (dp, "depth")):
                if not p.is_file():
                    missing.append(f"missing {what} image {p} ({src})")
            if missing and on_bad_frame == "error":
                raise DatasetError(missing[0])
            if missing:
                warnings.warn(f"skipping frame t={r.timestamp:.6f}: " + "; ".join(missing), DatasetWarning, stacklevel=3)
                missing = []
                continue
            records.append(FrameRecord(r.timestamp, rp, dp, rp.stem, src, depth_timestamp=d.timestamp))
        return records

    def _load_ground_truth(self, gt_path: Path, max_dt: float, interpolate: bool, on_bad_frame: str, left, right) -> None:
        """Ground truth is for scoring only: it never stops loading. Non-finite rows are warned about and left out;
        a file that cannot be used at all (a malformed line, no poses, no pose near any frame) is warned about, the
        sequence gets no ground truth and ``ground_truth_error`` says why (the evaluation reports it). ``on_bad_frame``
        is about frames, not ground truth."""
        if not gt_path.is_file():
            return
        try:
            self._read_ground_truth(gt_path, max_dt, interpolate, left, right)
        except DatasetError as e:
            self.ground_truth = None
            self.ground_truth_error = str(e)
            warnings.warn(f"ground truth not used (the run is not scored against it): {e}", DatasetWarning, stacklevel=3)

    def _read_ground_truth(self, gt_path: Path, max_dt: float, interpolate: bool, left, right) -> None:
        times, poses, lines = read_tum_poses(gt_path, nonfinite="keep")
        finite = np.all(np.isfinite(poses.reshape(len(poses), -1)), axis=1)
        if not finite.all():
            bad = [f"{gt_path}:{ln}" for ln in lines[~finite][:5]]
            warnings.warn(f"skipping {int((~finite).sum())} non-finite ground-truth poses: {', '.join(bad)}", DatasetWarning, stacklevel=3)
            times, poses = times[finite], poses[finite]
        if len(times) == 0:
            raise DatasetError(f"{gt_path}: no ground-truth poses")
        gt, valid = associate_ground_truth(self.timestamps, times, poses, max_dt, interpolate)
        if not valid.any():
            raise DatasetError(
                f"{gt_path}: empty association: no ground-truth pose within {max_dt} s of any of the {len(self)} frames "
                f"(frames {self.timestamps[0]:.3f}..{self.timestamps[-1]:.3f} s, poses {times.min():.3f}..{times.max():.3f} s)"
            )
        if not valid.all():
            warnings.warn(
                f"{gt_path}: {int((~valid).sum())} of {len(self)} frames have no ground-truth pose within {max_dt} s "
                "(marked invalid)", DatasetWarning, stacklevel=3,
            )  # fmt: skip
        self._set_ground_truth(gt, valid, left, right)


class BonnSequence(TUMSequence):
    """A BONN RGB-D Dynamic sequence: the TUM layout with BONN's intrinsics (see the module docstring
    for its ground-truth convention). Same arguments as :class:`TUMSequence`; ``camera`` is not used."""

    def _camera(self, path: Path, intrinsics, camera) -> CameraModel:
        if intrinsics is not None:
            return _resolve_camera(path, intrinsics, None)
        if camera:
            raise DatasetError(f"{path}: BONN sequences have one camera; camera={camera!r} does not apply")
        return BONN_CAMERA
