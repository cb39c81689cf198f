"""A whole run from a config: load the sequence, run DG-SLAM on its frames, write the outputs, evaluate.

The pipeline sees only the frames; ground truth (``Sequence.ground_truth``) and the synthetic scene's geometry
(``<sequence>/static_points.ply``) are used after the run, on the written files, by the project's evaluators.
"""
from __future__ import annotations

import logging
import shutil
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Callable, Iterable, Optional

import numpy as np
import torch
import yaml
from tqdm import tqdm

from dgslam.config import ConfigError, to_dict
from dgslam.data import load_sequence
from dgslam.data.tum import manifest_readout_ms
from dgslam.eval.run_eval import evaluate_run
from dgslam.masks.semantic import make_semantic_provider
from dgslam.masks.semantic.aligned import FrameAlignedSemantic
from dgslam.masks.semantic.cache import CachedPrior, cache_folder
from dgslam.render.cpu_kernel import kernel_origin
from dgslam.render.render import resolve_backend
from dgslam.slam import checkpoint, resolution
from dgslam.slam.config import SLAMConfig, load_slam_config
from dgslam.slam.outputs import RunWriter
from dgslam.slam.prefetch import prefetch
from dgslam.slam.resume import read_resume_checkpoint
from dgslam.slam.runlock import RunFolderLock
from dgslam.slam.system import DGSLAM
from dgslam.slam.worker import MappingWorkerError
from dgslam.utils.cli import resolve_device
from dgslam.eval.report import write_report

log = logging.getLogger("dgslam.slam")

SPILL_DIR = "spill"  # RUN_DIR/spill/: keyframe images beyond mapping.keyframes_in_memory, while the run goes on


def flatten_overrides(path: str | Path) -> list[str]:
    """A small YAML override file (e.g. ``configs/ablation/no_pruning.yaml``) -> ``["a.b=value", ...]``."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"override file not found: {path}")
    data = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: an override file must be a mapping")
    if "inherit_from" in data:
        raise ConfigError(f"{path}: an override file cannot use inherit_from (it applies on top of any config)")
    out: list[str] = []

    def walk(node, prefix):
        for k, v in node.items():
            key = f"{prefix}{k}"
            if isinstance(v, dict):
                walk(v, key + ".")
            else:
                out.append(f"{key}={yaml.safe_dump(v, default_flow_style=True).strip().removesuffix('...').strip()}")

    walk(data, "")
    return out


def load_run_config(config: str | Path, overrides: Iterable[str] = (), ablations: Iterable[str | Path] = (),
                    out: Optional[str] = None) -> SLAMConfig:
    """The config of a run: file, then each ablation file's keys, then ``key=value`` overrides, then ``--out``."""
    ov: list[str] = []
    for a in ablations:
        ov += flatten_overrides(a)
    ov += list(overrides)
    if out is not None:
        ov.append(f"output.dir={out}")
    return load_slam_config(config, ov)


def run_from_config(cfg: SLAMConfig, progress: bool = True, sequence=None, frontend_factory=None,
                    resume: bool = False, viewer: Optional[Callable] = None) -> dict:
    """Run DG-SLAM as ``cfg`` says; returns the final ``metrics.json`` content.

    ``resume``: continue from the last checkpoint in ``cfg.output.dir`` (:class:`dgslam.slam.checkpoint.CheckpointError`
    when there is none or its config differs). ``sequence`` replaces the loader (tests); ``frontend_factory`` replaces
    the front end (tests). ``viewer(seq, slam)``: an outer layer's hooks for this run (the live page,
    dgslam/viz/live.py, made by ``dgslam run --viewer``): an object with ``after_frame(slam, frame)``,
    ``finished(slam)`` (it may block, to keep a page up) and ``close()``; nothing here knows what it shows.

    The run holds the output folder's lock (dgslam/slam/runlock.py) from before it reads the checkpoint until it
    returns: a second process on the same folder gets :class:`dgslam.slam.runlock.RunFolderBusy` and touches nothing.
    """
    device = resolve_device(cfg.device)
    cfg, note = resolution.resolve(cfg, device)
    if note is not None:
        print(note, file=sys.stderr, flush=True)
    with RunFolderLock(cfg.output.dir):
        return _run_locked(cfg, device, progress, sequence, frontend_factory, resume, viewer)


def _run_locked(cfg: SLAMConfig, device: torch.device, progress: bool, sequence, frontend_factory, resume: bool,
                viewer: Optional[Callable]) -> dict:
    """:func:`run_from_config`'s body, with the run folder's lock held (``device``: ``cfg.device`` resolved)."""
    ck = read_resume_checkpoint(cfg) if resume else None
    t_setup = time.perf_counter()
    seq = load_sequence(cfg.data) if sequence is None else sequence
    setup = {"sequence_s": time.perf_counter() - t_setup}
    readout_ms = cfg.data.readout_ms  # auto: a synthetic manifest's sensor, else the camera's (Kinect v1), else 0
    if readout_ms == "auto":
        found = manifest_readout_ms(seq.path) if getattr(seq, "path", None) is not None else None
        camera = getattr(getattr(seq, "geometry", None), "camera", None)
        readout_ms = found if found is not None else float(getattr(camera, "readout_ms", 0.0))
    writer = RunWriter(cfg.output.dir, cfg, resume=ck is not None)
    slam = None
    live = None
    try:
        t1 = time.perf_counter()
        # provider auto: the one line saying which prior runs goes to the terminal too (it is in log.txt anyway)
        say = (lambda why: print(why, file=sys.stderr, flush=True)) if cfg.masks.use_semantic else None
        provider = make_semantic_provider(cfg.masks.semantic, seq.path, say=say)
        if provider.name == "mediapipe":  # a model prior: each frame's mask computed once, kept in semantic_auto/
            provider = CachedPrior(provider, cache_folder(provider, seq.path, cfg.output.dir))
        writer.write_metrics(semantic_prior=provider.name if cfg.masks.use_semantic else "none")
        semantic = FrameAlignedSemantic(provider, getattr(seq, "geometry", None))
        torch.manual_seed(cfg.seed)
        np.random.seed(cfg.seed % (2**32))
        slam = DGSLAM(cfg, seq.intrinsics, device, semantic, frontend_factory=frontend_factory,
                      spill_dir=str(Path(cfg.output.dir) / SPILL_DIR), readout_ms=float(readout_ms))
        start, loop_before = 0, 0.0
        if ck is not None:
            slam.restore(ck.main, ck.worker, ck.store)
            start, loop_before = ck.position, ck.loop_s
            log.info("resumed from the checkpoint after %d frames (next frame: sequence index %d)", ck.frames, start)
            # the trace of the frames after the checkpoint (done again now) is dropped: one timeline
            writer.metrics["trace"] = [p for p in writer.metrics.get("trace", []) if p[0] <= ck.frames]
            writer.write_metrics(resumed_at_frame=ck.frames, resumes=int(writer.metrics.get("resumes", 0)) + 1)
        saver = CheckpointSaver(cfg, to_dict(cfg), slam.keyframes_made, ck.store if ck is not None else None)
        if viewer is not None:
            live = viewer(seq, slam)
        setup["models_s"] = time.perf_counter() - t1
        t1 = time.perf_counter()
        setup["kernel"] = warm_up_renderer(cfg, device)
        setup["kernel_s"] = time.perf_counter() - t1
        writer.write_metrics(sequence=str(seq.path), frames_total=len(seq), device=str(device),
                             resolution=[slam.intr.width, slam.intr.height], readout_ms=float(readout_ms),
                             map_resolution=[slam.map_intr.width, slam.map_intr.height],
                             setup_s=time.perf_counter() - t_setup, setup=setup,
                             threads={"pipelined": cfg.slam.pipelined, "tracking": slam.threads.tracking,
                                      "mapping": slam.threads.mapping})
        bar = None
        if progress:
            bar = tqdm(total=len(seq), initial=start, unit="frame", desc="DG-SLAM", dynamic_ncols=True)
        t0 = time.perf_counter()
        n0 = slam.num_frames
        stop = _FirstInterrupt()
        position = start
        with stop:
            for frame in prefetch(frames_only(seq, start), cfg.slam.prefetch_frames):
                slam.step(frame)
                position = int(frame.index) + 1
                if live is not None:
                    live.after_frame(slam, frame)
                writer.progress(slam, loop_before + time.perf_counter() - t0)
                saver.after_frame(slam, position, loop_before + time.perf_counter() - t0)
                if stop.requested:
                    break
                if bar is not None:
                    el = time.perf_counter() - t0
                    bar.set_postfix(fps=f"{(slam.num_frames - n0) / max(el, 1e-9):.2f}", kf=slam.num_keyframes,
                                    gaussians=slam.map_size, refresh=False)
                    bar.update(1)
        if stop.requested:
            if bar is not None:
                bar.close()
            if slam.num_frames:
                saver.save(slam, position, loop_before + time.perf_counter() - t0)
            writer.interrupted(slam)
            write_run_report(writer.dir)
            return writer.metrics
        result = slam.finish(prefetch(frames_only(seq), cfg.slam.prefetch_frames))
        loop_s = loop_before + time.perf_counter() - t0
        if bar is not None:
            bar.close()
        writer.final(result, slam.num_frames, loop_s)
        evaluate_run(writer, seq)
        writer.write_metrics(status="done")
        write_run_report(writer.dir)
        if live is not None:
            live.finished(slam)
        checkpoint.remove(writer.dir)  # the run is complete: nothing left to resume
        shutil.rmtree(writer.dir / SPILL_DIR, ignore_errors=True)  # keyframe images kept on disk during the run
        return writer.metrics
    except BaseException as e:
        if slam is not None:
            slam.close(wait=False)  # the running mapping task ends, the queued ones are dropped: the map is stable
        writer.failed(slam, e)
        if not isinstance(e, (OSError, MappingWorkerError)):  # no further writes after a failed write
            write_run_report(writer.dir)
        raise
    finally:
        if slam is not None:
            slam.close(wait=False)
        if live is not None:
            live.close()
        writer.close()


def write_run_report(run_dir: Path) -> None:
    """``report.png`` / ``report.html`` (dgslam/eval/report.py) of the run folder; a failure is logged, never raised
    (the run's results stand without their picture)."""
    try:
        write_report(run_dir)
    except Exception as e:  # noqa: BLE001 - a figure must not fail a finished run
        log.warning("report.png not written: %s: %s", type(e).__name__, e)


class CheckpointSaver:
    """Takes a checkpoint of the run every ``output.checkpoint_every`` keyframes (and on request: Ctrl-C).

    The commit runs on the mapping worker after the map has caught up with the frames (dgslam.slam.system.DGSLAM.
    checkpoint), so in a pipelined run the loop does not wait for it.
    """

    def __init__(self, cfg: SLAMConfig, config: dict, keyframes_made: int, store=None):
        self.every = int(cfg.output.checkpoint_every)
        self.folder = checkpoint.folder_of(cfg.output.dir)
        self.config = config
        self.store = store if store is not None else checkpoint.BlobStore(self.folder / "blobs")
        self._last = keyframes_made  # DGSLAM.keyframes_made at the last checkpoint (or the start)

    def after_frame(self, slam: DGSLAM, position: int, loop_s: float) -> None:
        if self.every > 0 and slam.keyframes_made - self._last >= self.every:
            self.save(slam, position, loop_s)

    def save(self, slam: DGSLAM, position: int, loop_s: float) -> None:
        self._last = slam.keyframes_made
        frames = slam.num_frames

        def commit(main: bytes, side: bytes, names: set) -> None:
            checkpoint.write(self.folder, self.store, self.config, position, frames, loop_s, main, side, names)

        slam.checkpoint(commit, self.store)


class _FirstInterrupt:
    """Within the block, the first Ctrl-C (SIGINT) only sets ``requested`` (the loop ends after the current frame and
    writes the partial outputs); a second one interrupts at once. Only installed in the main thread."""

    def __init__(self):
        self.requested = False
        self._old = None

    def _handler(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        log.warning("interrupt: finishing the current frame, then writing the partial outputs (Ctrl-C again to stop "
                    "at once)")

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handler)
        return self

    def __exit__(self, *exc):
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
        return False


def warm_up_renderer(cfg: SLAMConfig, device: torch.device) -> str:
    """Load (or build just in time) the renderer the run will use, before the clock of the loop starts: a one-time
    cost, reported as ``setup_s``. Returns where the CPU kernel came from (``installed``, ``jit``, ``none``) or the
    backend's name."""
    used = resolve_backend(cfg.render.backend, device)
    if used != "cpu":
        return used
    return kernel_origin()


def frames_only(seq, start: int = 0):
    """The frames of a sequence from sequence index ``start`` on, nothing else (the pipeline's only input)."""
    frames = seq.frames_from(start) if (start and hasattr(seq, "frames_from")) else iter(seq)
    for frame in frames:
        if int(frame.index) >= start:
            yield frame
