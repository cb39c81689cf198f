"""Sensor realism: the same statistics for real and synthetic TUM-layout RGB-D folders, side by side.

A folder holds ``rgb.txt``, ``depth.txt``, ``groundtruth.txt``, ``rgb/``, ``depth/`` and optionally
``manifest.json`` (intrinsics; for synthetic folders also ``preset`` and ``config``). Both kinds are
read by :class:`~dgslam.data.tum.TUMSequence` and measured by the one code path below; only the first
``frames`` associated frames are used (0 = all). Statistics:

- ``sharpness``: mean over frames of the population variance of the Laplacian of the grey image at
  the file resolution (640 x 480), as stored (fr1 not undistorted: resampling would blur it). Grey =
  0.299 R + 0.587 G + 0.114 B in grey levels 0..255 (float); Laplacian = ``cv2.Laplacian`` with
  ``ksize=1``, the 4-neighbour kernel [[0, 1, 0], [1, -4, 1], [0, 1, 0]], border reflected
  (``BORDER_REFLECT_101``). Units: grey levels squared. Lower = blurrier.
- ``flow_cover``, ``flow_patch_residual``: the ``cover`` and ``ph.flow`` columns of
  ``scripts/bench_flow.py`` for its ``classical (default)`` variant (``FrontendConfig()``, no
  weights), ``init="zero"``, gap 1: :func:`dgslam.eval.flow.evaluate_pairs` on ``pairs``
  pairs (i, i + 1) spread over the frames by :func:`~dgslam.eval.flow.spread_pairs` (pairs
  without ground truth on both frames dropped), frames undistorted (fr1/fr2) and resized to
  ``resize``, ground truth slerp-interpolated to the colour timestamps. ``cover`` = fraction of the
  cells with a ground-truth correspondence that the operator trusts (weight > 0.5 on both axes);
  ``flow_patch_residual`` = mean zero-mean 8 x 8 patch residual (grey levels) at the trusted targets.
  Also ``flow_patch_residual_gt`` (``ph.GT``: the same at the ground-truth correspondences) and
  ``flow_epe_median`` (``EPE med``, working-res pixels).
- ``depth_hole_fraction``: mean over frames of the fraction of depth pixels without a reading (0).
- ``depth_step_mm``: for each centre depth d in ``step_depths_m`` (1, 2, 3 m), the smallest positive
  difference (mm) between the distinct depth values seen in the band [d (1 - r), d (1 + r)],
  r = ``step_bin_rel`` (3 %), pooled over all frames; NaN when the band holds fewer than 3 distinct
  values. The Kinect's disparity quantisation gives steps growing with d^2; a depth with continuous
  noise shows the PNG's storage step (0.2 mm at 5000 units per metre).
- ``brightness_change``: mean over consecutive frame pairs of |mean grey(t + 1) - mean grey(t)|
  (grey levels 0..255; auto-exposure and scene change both move it). ``mean_grey``: the mean grey.
- ``speed_mps``, ``turn_dps``: total camera-centre path length and total rotation angle between
  consecutive frames, divided by the total time between them (m/s, deg/s), over the consecutive
  pairs whose frames both have ground truth. Per-frame ground truth is the loader's: the slerp of
  the two ``groundtruth.txt`` rows around the frame's timestamp (both within 0.02 s; else the
  nearest row within 0.02 s; else the frame has none), poses camera-to-world.

Table columns (:func:`format_markdown`): ``ph.flow`` / ``ph.GT`` = ``flow_patch_residual`` /
``flow_patch_residual_gt``, ``holes`` = ``depth_hole_fraction``, ``step@<d>m`` = ``depth_step_mm``.

Example::

    opts = RealismOptions(frames=100)
    row = measure_sequence("../shared/data/tum_fr1_rpy_head100", "real", opts)
    print(format_markdown([row]))
"""
from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Literal, Optional, Union

import cv2
import numpy as np
import torch

from dgslam.data.sequence import DatasetWarning, Sequence
from dgslam.data.synthetic.contact_sheet import depth_colormap, label_tile
from dgslam.data.tum import MANIFEST, TUMSequence
from dgslam.eval.rpe import rotation_angle_deg
from dgslam.frontend.config import FrontendConfig
from dgslam.eval.flow import FlowAccuracy, evaluate_pairs, spread_pairs
from dgslam.frontend.operators import make_update_operator

Kind = Literal["real", "synthetic"]
Progress = Callable[[int, int], None]  # (done, total), called after each step

GREY_WEIGHTS = (0.299, 0.587, 0.114)  # BT.601 luma, the weights of dgslam.eval.flow's patch residual
LAPLACIAN_KSIZE = 1  # cv2's 4-neighbour Laplacian
MIN_STEP_VALUES = 3  # distinct depths a band needs before its smallest step means anything

# The JSON row contract of scripts/realism_report.py (rows carry more keys, see measure_sequence).
ROW_KEYS = (
    "sequence", "kind", "profile", "sharpness", "flow_cover", "flow_patch_residual",
    "depth_hole_fraction", "brightness_change", "speed_mps", "turn_dps",
)  # fmt: skip


@dataclass(frozen=True)
class RealismOptions:
    """How a folder is measured (see the module docstring for each statistic).

    frames: use the first ``frames`` associated frames (0 = all). pairs: gap-1 flow pairs.
    resize: ``(width, height)`` pixels of the flow's working resolution. camera: TUM camera name or
    ``FX,FY,CX,CY`` (``""`` = manifest.json, else the name in the path). undistort: undistort the
    flow's frames (fr1/fr2 only; the image statistics never are). step_depths_m, step_bin_rel: band
    centres (metres) and relative half-width of the depth-step statistic. device: torch device of the flow.
    """

    frames: int = 0
    pairs: int = 16
    resize: tuple[int, int] = (320, 240)
    camera: str = ""
    undistort: bool = True
    step_depths_m: tuple[float, ...] = (1.0, 2.0, 3.0)
    step_bin_rel: float = 0.03
    device: str = "cpu"


def grey_levels(rgb: np.ndarray) -> np.ndarray:
    """``rgb [H, W, 3]`` float in [0, 1] -> grey ``[H, W]`` float32 in 0..255 (BT.601 weights)."""
    return (np.asarray(rgb, np.float32) @ np.asarray(GREY_WEIGHTS, np.float32)) * np.float32(255.0)


def laplacian_variance(grey: np.ndarray, ksize: int = LAPLACIAN_KSIZE) -> float:
    """Population variance of ``cv2.Laplacian(grey [H, W])`` (float64, reflected border); grey levels^2."""
    return float(cv2.Laplacian(np.asarray(grey, np.float64), cv2.CV_64F, ksize=ksize).var())


def depth_hole_fraction(depth: np.ndarray) -> float:
    """Fraction of ``depth [H, W]`` (metres) pixels without a reading (not > 0)."""
    return float(np.mean(~(np.asarray(depth) > 0)))


def distinct_depths_near(depth: np.ndarray, centre_m: float, rel_halfwidth: float) -> np.ndarray:
    """Distinct values of ``depth [H, W]`` (metres) in ``[c (1 - r), c (1 + r)]`` -> sorted int64 micrometres."""
    d = np.asarray(depth, np.float64)
    band = d[(d >= centre_m * (1 - rel_halfwidth)) & (d <= centre_m * (1 + rel_halfwidth))]
    return np.unique(np.round(band * 1e6).astype(np.int64))


def smallest_step_mm(values_um: np.ndarray, min_values: int = MIN_STEP_VALUES) -> float:
    """Smallest positive difference (mm) between distinct ``values_um [K]`` (micrometres); NaN if K < min_values."""
    v = np.unique(np.asarray(values_um, np.int64))
    if len(v) < min_values:
        return float("nan")
    return float(np.diff(v).min()) / 1000.0


def mean_abs_change(x: np.ndarray) -> float:
    """Mean of |x[t + 1] - x[t]| over ``x [N]``; NaN when N < 2."""
    x = np.asarray(x, np.float64)
    return float(np.abs(np.diff(x)).mean()) if len(x) >= 2 else float("nan")


def motion_rates(times: np.ndarray, poses_c2w: np.ndarray, valid: np.ndarray) -> tuple[float, float]:
    """Mean camera speed (m/s) and rotation rate (deg/s) between consecutive frames.

    times [N] seconds, poses_c2w [N, 4, 4] camera-to-world, valid [N] bool. Sums the camera-centre
    distance and relative rotation angle over the pairs (t, t + 1) valid at both ends and divides by
    their summed time; NaN when there is no such pair.
    """
    times, P = np.asarray(times, np.float64), np.asarray(poses_c2w, np.float64)
    ok = np.asarray(valid, bool)
    ok = ok[:-1] & ok[1:]
    dt = np.diff(times)[ok]
    if len(dt) == 0 or dt.sum() <= 0:
        return float("nan"), float("nan")
    P0, P1 = P[:-1][ok], P[1:][ok]
    dist = np.linalg.norm(P1[:, :3, 3] - P0[:, :3, 3], axis=-1)
    R01 = np.swapaxes(P0[:, :3, :3], 1, 2) @ P1[:, :3, :3]
    return float(dist.sum() / dt.sum()), float(rotation_angle_deg(R01).sum() / dt.sum())


@dataclass
class ImageStats:
    """Per-folder image statistics (see the module docstring); depth_step_mm keyed ``"<d>m"``."""

    frames: int
    sharpness: float
    depth_hole_fraction: float
    depth_step_mm: dict[str, float]
    brightness_change: float
    mean_grey: float


def image_statistics(
    seq: Sequence,
    step_depths_m: tuple[float, ...] = (1.0, 2.0, 3.0),
    step_bin_rel: float = 0.03,
    on_frame: Optional[Progress] = None,
) -> ImageStats:
    """One pass over ``seq`` (read as given; the report uses file resolution, not undistorted) -> :class:`ImageStats`."""
    sharp, holes, means = [], [], []
    bands: list[np.ndarray] = [np.zeros(0, np.int64) for _ in step_depths_m]
    for i in range(len(seq)):
        fr = seq[i]
        g = grey_levels(fr.rgb)
        sharp.append(laplacian_variance(g))
        means.append(float(g.mean(dtype=np.float64)))
        holes.append(depth_hole_fraction(fr.depth))
        for b, c in enumerate(step_depths_m):
            bands[b] = np.union1d(bands[b], distinct_depths_near(fr.depth, c, step_bin_rel))
        if on_frame is not None:
            on_frame(i + 1, len(seq))
    return ImageStats(
        frames=len(sharp),
        sharpness=float(np.mean(sharp)),
        depth_hole_fraction=float(np.mean(holes)),
        depth_step_mm={f"{c:g}m": smallest_step_mm(v) for c, v in zip(step_depths_m, bands)},
        brightness_change=mean_abs_change(np.asarray(means)),
        mean_grey=float(np.mean(means)),
    )


def flow_statistics(
    seq: Sequence, pairs: int, device: Union[str, torch.device] = "cpu", on_pair: Optional[Progress] = None
) -> Optional[FlowAccuracy]:
    """bench_flow's ``classical (default)``, init zero, gap 1, on ``pairs`` pairs spread over ``seq``.

    ``seq`` is read as given (the caller picks resolution and undistortion). None when the sequence
    has no ground truth or no gap-1 pair with ground truth at both ends. ``on_pair(done, total)``: progress.
    """
    gt = seq.ground_truth
    if gt is None:
        return None
    chosen = spread_pairs(len(seq), (1,), pairs, seq.ground_truth_valid())
    if not chosen:
        return None
    frames = {k: seq[k] for k in sorted({k for p in chosen for k in p})}
    cfg = FrontendConfig()
    cfg.weights = None  # the weight-free classical operator with its default settings
    op = make_update_operator(cfg, torch.device(device))
    return evaluate_pairs(op, frames, gt.poses, seq.intrinsics, chosen, "zero", on_pair)


def read_manifest(folder: Union[str, Path]) -> dict:
    """``folder/manifest.json`` as a dict ({} when absent or not a JSON object)."""
    p = Path(folder) / MANIFEST
    if not p.is_file():
        return {}
    data = json.loads(p.read_text(encoding="utf-8"))
    return data if isinstance(data, dict) else {}


def sensor_profile(manifest: dict) -> str:
    """``manifest["config"]["sensor"]["profile"]`` as a string, "" when any level is missing."""
    sensor = (manifest.get("config") or {}).get("sensor") or {}
    return str(sensor.get("profile", "")) if isinstance(sensor, dict) else ""


def _stage(progress: Optional[Callable[[str, int, int], None]], name: str) -> Optional[Progress]:
    """``progress`` bound to one stage name (None stays None)."""
    if progress is None:
        return None
    return lambda done, total: progress(name, done, total)


def measure_sequence(
    path: Union[str, Path],
    kind: Kind,
    opts: RealismOptions = RealismOptions(),
    progress: Optional[Callable[[str, int, int], None]] = None,
) -> dict[str, Any]:
    """All statistics of one folder -> a row: the :data:`ROW_KEYS` plus ``preset``, ``path``,
    ``frames``, ``depth_step_mm`` (dict), ``flow_patch_residual_gt``, ``flow_epe_median``,
    ``flow_pairs``, ``mean_grey``. Floats are NaN where a statistic cannot be computed.
    ``progress(stage, done, total)`` is called per frame (stage ``"frames"``) and flow pair (``"flow"``)."""
    path = Path(path)
    manifest = read_manifest(path)
    end = opts.frames if opts.frames > 0 else -1
    common = dict(camera=opts.camera or None, end=end, gt_interpolate=True)
    seq = TUMSequence(path, **common)  # file resolution, not undistorted
    img = image_statistics(seq, opts.step_depths_m, opts.step_bin_rel, _stage(progress, "frames"))
    gt = seq.ground_truth
    speed, turn = (float("nan"), float("nan")) if gt is None else motion_rates(gt.timestamps, gt.poses, seq.ground_truth_valid())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DatasetWarning)  # the same frames: seq above has warned already
        flow_seq = TUMSequence(path, resize=opts.resize, undistort=opts.undistort, **common)
    acc = flow_statistics(flow_seq, opts.pairs, opts.device, _stage(progress, "flow"))
    nan = float("nan")
    return {
        "sequence": path.name,
        "kind": kind,
        "profile": sensor_profile(manifest),
        "preset": str(manifest.get("preset", "")),
        "path": str(path),
        "frames": img.frames,
        "sharpness": img.sharpness,
        "flow_cover": acc.coverage if acc else nan,
        "flow_patch_residual": acc.photo_flow if acc else nan,
        "flow_patch_residual_gt": acc.photo_gt if acc else nan,
        "flow_epe_median": acc.epe_median if acc else nan,
        "flow_pairs": acc.pairs if acc else 0,
        "depth_hole_fraction": img.depth_hole_fraction,
        "depth_step_mm": img.depth_step_mm,
        "brightness_change": img.brightness_change,
        "mean_grey": img.mean_grey,
        "speed_mps": speed,
        "turn_dps": turn,
    }


def json_safe(obj: Any) -> Any:
    """``obj`` with every non-finite float replaced by None (strict JSON has no NaN)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    return obj


def format_markdown(rows: list[dict[str, Any]]) -> str:
    """Rows of :func:`measure_sequence` -> a markdown table (one line per folder)."""
    steps = sorted({k for r in rows for k in r.get("depth_step_mm", {})}, key=lambda k: float(k[:-1]))
    head = ["sequence", "kind", "profile", "frames", "sharpness", "flow cover", "ph.flow", "ph.GT", "EPE med px",
            "holes", *[f"step@{k} mm" for k in steps], "bright. change", "speed m/s", "turn deg/s"]  # fmt: skip
    f = lambda v, p: "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{p}f}"
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["sequence"], r["kind"], r.get("profile") or "-", str(r["frames"]), f(r["sharpness"], 1),
                 f(r["flow_cover"], 3), f(r["flow_patch_residual"], 2), f(r["flow_patch_residual_gt"], 2),
                 f(r["flow_epe_median"], 3), f(r["depth_hole_fraction"], 3),
                 *[f(r["depth_step_mm"].get(k), 2) for k in steps],
                 f(r["brightness_change"], 2), f(r["speed_mps"], 3), f(r["turn_dps"], 1)]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def sheet_row(path: Union[str, Path], kind: str, frames: int = 0, tiles: int = 3, tile_width: int = 320) -> np.ndarray:
    """One row of a side-by-side picture: ``tiles`` frames spread over the folder's first ``frames`` (0 = all),
    each as colour then colour-mapped depth (black = no reading) -> RGB ``[h, 2 * tiles * tile_width, 3]`` uint8."""
    path = Path(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DatasetWarning)
        seq = TUMSequence(path, end=frames if frames > 0 else -1)
    out = []
    for k in range(tiles):
        i = int(round((k + 0.5) / tiles * (len(seq) - 1)))
        f = seq[i]
        rgb = np.clip(np.round(f.rgb * 255), 0, 255).astype(np.uint8)
        depth = depth_colormap(np.round(f.depth * 5000).astype(np.uint16), 5000.0, max_depth=5.0)
        th = int(round(tile_width * rgb.shape[0] / rgb.shape[1]))
        for img, text in ((rgb, f"{path.name} ({kind}) #{i}"), (depth, "depth")):
            out.append(cv2.resize(label_tile(img, text), (tile_width, th), interpolation=cv2.INTER_AREA))
    return np.concatenate(out, 1)

