"""What a run writes into its output folder, atomically, so that a crash mid-run leaves a readable folder.

Layout::

    config.yaml          the resolved config (every key)
    log.txt              the run's log (tracking fallbacks, Gaussian-cap warnings, ...)
    metrics.json         status (running | interrupted | evaluating | failed | done), counts, timing, peak memory (and
                         peak_gpu_mb, the GPU's, on CUDA), a trace
                         of [frames, loop seconds, resident MiB, Gaussians, keyframes] every output.save_every frames;
                         frames_lost, relocalisations, losses (and loss_times: their first and last time stamps);
                         keyframe_dynamic [frame, time stamp, dynamic fraction] per keyframe; ATE/recon/render metrics
    checkpoint/          the last checkpoint (dgslam/slam/checkpoint.py), while the run is unfinished
    run.lock             held (flock) by the process writing the folder: a second one is refused (dgslam/slam/runlock.py)
    spill/               keyframe images beyond mapping.keyframes_in_memory, while the run is unfinished
    traj_est.txt         every tracked frame's camera-to-world pose, TUM format (while running: the online poses so far);
                         frames with no pose are left out: those lost (tracking loss; metrics.json frames_lost, losses
                         as [first, last] frame) and those whose time stamp went back (frames_skipped)
    traj_keyframes.txt   the keyframes' poses, TUM format
    map.ply              the Gaussian map, 3DGS PLY layout
    mesh.ply             TSDF fusion of rendered depth/colour at the keyframe poses
    keyframes/<frame>_{render,input,mask}.png   map render (with the keyframe's estimated exposure), input colour,
                         motion mask (255 = dynamic)
    preview/<frame>.png  render | input | mask side by side, for a few keyframes
"""
from __future__ import annotations

import json
import logging
import os
import resource
import sys
import time
from pathlib import Path
from typing import Optional

import numpy as np
import torch

from dgslam.config import write_yaml_atomic
from dgslam.eval.mesh import fuse_tsdf, rendered_views, write_mesh_atomic
from dgslam.eval.trajectory import Trajectory, write_trajectory
from dgslam.slam.config import SLAMConfig
from dgslam.utils.image_io import write_image_atomic
from dgslam.utils.io import write_json_atomic

log = logging.getLogger("dgslam.slam")


def current_memory_mb() -> float:
    """Resident memory of this process now (MiB; Linux /proc, else the peak)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        return peak_memory_mb()


def peak_memory_mb() -> float:
    """Peak resident memory of this process so far (MiB)."""
    r = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return r / 1024.0 if sys.platform != "darwin" else r / (1024.0 * 1024.0)


def evenly_spread(ids: list[int], count: int) -> list[int]:
    """``count`` items of ``ids`` spread evenly (first and last included); ``count < 0`` = all."""
    if count < 0 or count >= len(ids):
        return list(ids)
    if count == 0:
        return []
    pick = np.unique(np.round(np.linspace(0, len(ids) - 1, count)).astype(int))
    return [ids[i] for i in pick]


class RunWriter:
    """Writes a run folder (see the module docstring); also attaches ``log.txt`` to the ``dgslam`` logger."""

    def __init__(self, out_dir: str | os.PathLike, cfg: SLAMConfig, resume: bool = False):
        self.dir = Path(out_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.cfg = cfg
        self.t_start = time.perf_counter()
        self.metrics: dict = {}
        if resume:  # a resumed run keeps the counts of the first part and appends to its log
            try:
                old = json.loads((self.dir / "metrics.json").read_text(encoding="utf-8"))
                self.metrics.update(old if isinstance(old, dict) else {})
            except (OSError, ValueError):
                pass
            for k in ("error", "fps", "loop_s", "ate", "ate_rmse_m", "ate_error", "recon", "psnr", "ssim"):
                self.metrics.pop(k, None)
        self.metrics["status"] = "running"
        self._last_progress = -1
        write_yaml_atomic(cfg, self.dir / "config.yaml")
        self._handler = logging.FileHandler(self.dir / "log.txt", mode="a" if resume else "w", encoding="utf-8")
        self._handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
        level = getattr(logging, cfg.output.log_level.upper(), None)
        if not isinstance(level, int):
            raise ValueError(f"output.log_level = {cfg.output.log_level!r}: expected DEBUG, INFO or WARNING")
        self._handler.setLevel(level)
        root = logging.getLogger("dgslam")
        root.addHandler(self._handler)
        if root.level == logging.NOTSET or root.level > level:
            root.setLevel(level)
        self.write_metrics()

    # ------------------------------------------------------------------ pieces
    def write_metrics(self, **update) -> None:
        self.metrics.update(update)
        self.metrics["wall_s"] = time.perf_counter() - self.t_start
        self.metrics["peak_mb"] = peak_memory_mb()
        if torch.cuda.is_available() and torch.cuda.is_initialized():  # the GPU's peak, where the run used one
            self.metrics["peak_gpu_mb"] = torch.cuda.max_memory_allocated() / 2**20
        write_json_atomic(self.dir / "metrics.json", _jsonable(self.metrics))

    def write_trajectory(self, timestamps: np.ndarray, poses: np.ndarray, name: str = "traj_est.txt") -> Path:
        return write_trajectory(self.dir / name, Trajectory(np.asarray(timestamps), np.asarray(poses)))

    def progress(self, slam, loop_s: Optional[float] = None) -> None:
        """Periodic write (every ``output.save_every`` frames): the online trajectory so far and the counts; with
        ``loop_s`` (seconds of SLAM loop so far) also a point of ``metrics.json``'s ``trace`` (frames, loop_s, rss_mb,
        gaussians, keyframes: how the rate and memory evolve over a long run)."""
        n = slam.num_frames
        every = self.cfg.output.save_every
        if every > 0 and n % every == 0 and n != self._last_progress:
            self._last_progress = n
            t, P = slam.current_trajectory()
            self.write_trajectory(t, P)
            if loop_s is not None:
                self.metrics.setdefault("trace", []).append(
                    [n, round(loop_s, 3), round(current_memory_mb(), 1), int(slam.map_size), slam.num_keyframes])
            self.write_metrics(frames=n, keyframes=slam.num_keyframes, num_gaussians=slam.map_size, partial=True,
                               **slam.loss_summary())

    def _write_partial(self, slam) -> None:
        """The online trajectory so far and the map as it is (the caller makes the map stable first)."""
        if slam is not None and slam.num_frames:
            t, P = slam.current_trajectory()
            self.write_trajectory(t, P)
            view = slam.map_view(wait=False)  # stable: the caller synced, or stopped the worker
            if view.size:
                view.gmap.export_ply(self.dir / "map.ply")

    def failed(self, slam, exc: BaseException) -> None:
        """Write what was done before ``exc``: the online trajectory, the map so far, the error."""
        try:
            if slam is not None:
                self.metrics.update(slam.loss_summary())
            cause = exc.__cause__ if exc.__cause__ is not None else exc
            detail = f"{type(exc).__name__}: {exc}" + (f" ({cause})" if cause is not exc and str(cause) not in str(exc) else "")
            self.write_metrics(status="failed", error=detail, partial=True, frames=0 if slam is None else slam.num_frames)
        except Exception as e2:  # never hide the original error
            log.error("could not write metrics.json: %s", e2)
        try:
            self._write_partial(slam)
        except Exception as e2:
            log.error("could not write the partial outputs: %s", e2)
        log.error("run failed: %s: %s", type(exc).__name__, exc)

    def interrupted(self, slam) -> None:
        """Ctrl-C: write what was done (the online trajectory, the map after the mapping tasks already submitted) and
        mark the run ``interrupted``."""
        n = 0 if slam is None else slam.num_frames
        if n:
            slam.sync()
        self._write_partial(slam)
        if slam is not None:
            self.write_metrics(**slam.loss_summary())
        self.write_metrics(status="interrupted", partial=True, frames=n,
                           keyframes=0 if slam is None else slam.num_keyframes,
                           num_gaussians=0 if slam is None else slam.map_size)
        log.warning("run interrupted after %d frames: partial outputs written to %s", n, self.dir)

    def final(self, result, frames: int, loop_s: float) -> None:
        """Write every output of a finished run (``result``: :class:`dgslam.slam.result.SLAMResult`; ``loop_s``: seconds of SLAM, outputs excluded)."""
        cfg = self.cfg
        self.write_trajectory(result.timestamps, result.poses)
        kf_t = result.timestamps[result.keyframe_indices] if result.keyframe_indices else np.zeros(0)
        if len(kf_t):
            self.write_trajectory(kf_t, result.keyframe_poses, "traj_keyframes.txt")
        mapper = result.mapper
        if len(mapper):
            mapper.gmap.export_ply(self.dir / "map.ply")
        kf_ids = list(mapper.order)
        self._keyframe_images(mapper, evenly_spread(kf_ids, cfg.output.keyframe_images),
                              evenly_spread(kf_ids, cfg.output.preview_images))
        mesh_info = {}
        if cfg.output.mesh and len(mapper):
            t0 = time.perf_counter()
            mesh = fuse_tsdf(rendered_views(mapper, kf_ids, cfg.output.mesh_min_opacity, cfg.output.mesh_max_depth_std), mapper.intr,
                             cfg.output.mesh_voxel, cfg.output.mesh_trunc, cfg.output.mesh_depth_max)
            write_mesh_atomic(mesh, self.dir / "mesh.ply")
            mesh_info = {"mesh_vertices": len(mesh.vertices), "mesh_triangles": len(mesh.triangles),
                         "mesh_s": time.perf_counter() - t0}
        tr = [k.tracking for k in result.keyframes]
        fine = [t for t in tr if t is not None]
        mp = [k.mapping for k in result.keyframes]
        wall = time.perf_counter() - self.t_start
        self.write_metrics(
            status="evaluating", partial=False, frames=frames, keyframes=len(kf_ids), num_gaussians=len(mapper),
            fps=frames / max(loop_s, 1e-9), loop_s=loop_s,
            timing_s=result.timing,
            tracking={
                "refined": sum(t.refined for t in fine), "kept_coarse": sum(not t.refined for t in fine),
                "failures": sum(t.failure for t in fine), "not_run": sum(t is None for t in tr),
                "mean_jump_cm": float(np.mean([t.jump_translation * 100 for t in fine if t.refined])) if any(t.refined for t in fine) else None,
            },
            mapping={
                "added_stage1": sum(m.added_stage1 for m in mp), "added_stage2": sum(m.added_stage2 for m in mp),
                "dropped_by_radius": sum(m.dropped_by_radius for m in mp), "dropped_by_cap": sum(m.dropped_by_cap for m in mp),
                "pruned_rules": sum(m.pruned_rules for m in mp), "pruned_faded": sum(m.pruned_faded for m in mp),
                "pruned_recheck": sum(m.pruned_recheck for m in mp),
                "cap_reached": mapper.cap_warned > 0,
                "iters": sum(m.iters for m in mp),
                "novelty": [round(m.novelty, 4) for m in mp],
                "keyframes_resident": mapper.keyframes.resident, "keyframe_loads": mapper.keyframes.loads,
            },
            mean_dynamic_fraction=float(np.mean([k.dynamic_fraction for k in result.keyframes])) if result.keyframes else None,
            run_wall_s=wall, **mesh_info,
            frames_lost=len(result.frames_lost), relocalisations=result.relocalisations, losses=result.losses,
            loss_times=result.loss_times,
            keyframe_dynamic=[[k.frame_index, round(float(k.timestamp), 6), round(float(k.dynamic_fraction), 5)]
                              for k in result.keyframes],
            frames_skipped=len(result.frames_skipped), pose_check_failures=result.pose_check_failures,
        )

    def _keyframe_images(self, mapper, ids: list[int], preview: list[int]) -> None:
        for k in sorted(set(ids) | set(preview)):
            kf = mapper.keyframes[k]
            with torch.no_grad():
                out = mapper.render(kf.pose_c2w)
            # the map as this keyframe saw it: its estimated affine brightness applied (mapping.exposure)
            ren = _u8(mapper.apply_exposure(k, out.color).permute(1, 2, 0))
            inp = _u8(kf.rgb.permute(1, 2, 0))
            msk = ((~kf.static).cpu().numpy().astype(np.uint8)) * 255
            if k in ids:
                write_image_atomic(self.dir / "keyframes" / f"{k:06d}_render.png", ren)
                write_image_atomic(self.dir / "keyframes" / f"{k:06d}_input.png", inp)
                write_image_atomic(self.dir / "keyframes" / f"{k:06d}_mask.png", msk)
            if k in preview:
                write_image_atomic(self.dir / "preview" / f"{k:06d}.png", np.concatenate([ren, inp, np.repeat(msk[..., None], 3, 2)], 1))

    def close(self) -> None:
        logging.getLogger("dgslam").removeHandler(self._handler)
        self._handler.close()


def _u8(t: torch.Tensor) -> np.ndarray:
    return (t.detach().clamp(0, 1).cpu().numpy() * 255 + 0.5).astype(np.uint8)


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, float) and not np.isfinite(x):
        return None
    return x
