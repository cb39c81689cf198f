"""The mapping side of the loop: the map, its keyframe copies, their exposures, the map's depth bias and the worker.

Everything the loop changes on this side is a frozen task record (:class:`MapKeyframeTask`, :class:`PosesTask`,
:class:`StaticTask`) run in submission order by the mapping worker (dgslam/slam/worker.py; ``slam.pipelined``).
What the loop reads from it is a :class:`MapView`, which waits for every task submitted before it (so fine tracking
sees the map the sequential order would have). No other object writes here.
"""
from __future__ import annotations

import time
import weakref
from dataclasses import dataclass
from typing import Callable, Optional, Union

import torch

from dgslam.gaussians.map import GaussianMap
from dgslam.geometry.camera import Intrinsics
from dgslam.mapping.keyframe import MapKeyframe, downscale_images, downscale_static
from dgslam.mapping.mapper import Mapper
from dgslam.slam.config import SLAMConfig
from dgslam.slam.result import KeyframeInfo
from dgslam.slam.worker import MappingWorker
from dgslam.tracking.fine import FineTracker, TrackingResult

Tensor = torch.Tensor


@dataclass(frozen=True)
class MapKeyframeTask:
    """Map keyframe ``index`` (run resolution: rgb ``[3, H, W]``, depth ``[H, W]`` m, dynamic ``[H, W]`` bool) at
    camera-to-world ``pose``; ``coarse`` and ``tracking`` are recorded in its :class:`KeyframeInfo`."""

    index: int
    timestamp: float
    rgb: Tensor
    depth: Tensor
    dynamic: Tensor
    pose: Tensor
    coarse: Tensor
    tracking: Optional[TrackingResult]


@dataclass(frozen=True)
class PosesTask:
    """New camera-to-world poses of mapped keyframes (the front end's BA moved them): index -> ``[4, 4]``."""

    poses: dict


@dataclass(frozen=True)
class StaticTask:
    """Keyframe ``index``'s re-judged motion mask, ``dynamic [H, W]`` bool at the run's resolution."""

    index: int
    dynamic: Tensor


@dataclass(frozen=True)
class ReadTask:
    """A read of the map in task order (the viewer's copies): ``fn(view)`` on the worker."""

    fn: Callable[["MapView"], None]
    name: str


@dataclass(frozen=True)
class CheckpointTask:
    """The map side's state after the tasks before it: ``write(state_dict)`` on the worker."""

    write: Callable[[dict], None]
    name: str


Task = Union[MapKeyframeTask, PosesTask, StaticTask, ReadTask, CheckpointTask]


@dataclass(frozen=True)
class MapView:
    """The map as every task submitted before :meth:`MapSide.view` left it (read-only by convention).

    gmap: the Gaussians; size: their number; exposure: ``(a, b)`` of the last mapped keyframe (the start of the next
    frame's brightness); depth_bias: metres, the map's rendered-minus-sensor depth at its last keyframe;
    mapper: the keyframe copies (``mapper.keyframes``, ``mapper.order``) and the map's camera (``mapper.intr``).
    """

    gmap: GaussianMap
    size: int
    exposure: tuple[float, float]
    depth_bias: float
    mapper: Mapper


class MapSide:
    """Owns the :class:`Mapper`, the :class:`KeyframeInfo` log, the depth bias and the worker (module docstring).

    ``bias_of``: the fine tracker whose :meth:`~dgslam.tracking.fine.FineTracker.measure_depth_bias` measures the
    bias after each keyframe (``tracking.depth_bias_correction``).
    """

    def __init__(self, cfg: SLAMConfig, intr: Intrinsics, device: torch.device, threads: int,
                 bias_of: FineTracker, spill_dir: Optional[str] = None):
        self.cfg = cfg
        self.mapper = Mapper(cfg.mapping, cfg.render, intr, device, spill_dir=spill_dir)
        self.bias_of = bias_of
        self.depth_bias = 0.0
        self.infos: list[KeyframeInfo] = []
        self.size = 0  # Gaussians after the last finished task (readable while the worker runs)
        self.mapping_s = 0.0
        self.wait_s = 0.0
        self.worker = MappingWorker(cfg.slam.pipelined, threads)
        # the worker thread stops when this object goes away (or at interpreter exit) even if close() is never called
        weakref.finalize(self, self.worker.close, False)

    # ------------------------------------------------------------------ the loop's side
    def submit_all(self, tasks: list[Task]) -> None:
        """Queue ``tasks`` after every task submitted before (run them now when sequential)."""
        for t in tasks:
            if isinstance(t, MapKeyframeTask):
                self.worker.submit(self._map, t, name=f"map keyframe {t.index}")
            elif isinstance(t, PosesTask):
                if t.poses:
                    self.worker.submit(self._poses, t, name="update keyframe poses")
            elif isinstance(t, StaticTask):
                self.worker.submit(self._static, t, name=f"update static mask of keyframe {t.index}")
            elif isinstance(t, ReadTask):
                self.worker.submit(lambda fn=t.fn: fn(self._view()), name=t.name)
            elif isinstance(t, CheckpointTask):
                self.worker.submit(lambda w=t.write: w(self.state_dict()), name=t.name)
            else:
                raise TypeError(f"MapSide: unknown task {type(t).__name__}")

    def wait(self) -> None:
        """Block until every submitted task has run."""
        t0 = time.perf_counter()
        self.worker.wait()
        self.wait_s += time.perf_counter() - t0

    def view(self) -> MapView:
        """The map after every task submitted so far (waits for them)."""
        self.wait()
        return self._view()

    def current(self) -> MapView:
        """The map as it is now, without waiting (the caller knows no task is running: the worker stopped)."""
        return self._view()

    def _view(self) -> MapView:
        m = self.mapper
        exposure = m.exposure(m.order[-1]) if m.order else (0.0, 0.0)
        return MapView(m.gmap, len(m), exposure, self.depth_bias, m)

    def close(self, wait: bool = True) -> None:
        self.worker.close(wait=wait)

    # ------------------------------------------------------------------ the worker's side
    def _map(self, t: MapKeyframeTask) -> None:
        """Mapping of keyframe ``t.index`` and the map's depth bias there."""
        t0 = time.perf_counter()
        cfg = self.cfg
        m = self.mapper
        r, d, s = downscale_images(t.rgb, t.depth, ~t.dynamic, cfg.mapping.downscale)
        refined = t.tracking is not None and t.tracking.refined
        exposure = t.tracking.exposure if refined else (m.exposure(m.order[-1]) if m.order else (0.0, 0.0))
        stats = m.map_keyframe(MapKeyframe(t.index, r, d, s, t.pose, exposure=exposure))
        if cfg.tracking.enabled and cfg.tracking.depth_bias_correction:
            _, dt_, st_ = downscale_images(t.rgb, t.depth, ~t.dynamic, cfg.tracking.downscale)
            self.depth_bias = self.bias_of.measure_depth_bias(m.gmap, dt_, st_, t.pose)
        self.infos.append(KeyframeInfo(t.index, t.timestamp, t.coarse, t.tracking, stats,
                                       float(t.dynamic.float().mean())))
        self.size = len(m)
        self.mapping_s += time.perf_counter() - t0

    def _poses(self, t: PosesTask) -> None:
        for k, P in t.poses.items():
            self.mapper.update_pose(k, P)

    def _static(self, t: StaticTask) -> None:
        self.mapper.update_static(t.index, downscale_static(~t.dynamic, self.cfg.mapping.downscale))

    # ------------------------------------------------------------------ checkpoints (taken on the worker, in order)
    STATE_VERSION = 1

    def state_dict(self) -> dict:
        return {"version": self.STATE_VERSION, "mapper": self.mapper.state_dict(), "infos": list(self.infos),
                "depth_bias": self.depth_bias, "size": self.size, "mapping_s": self.mapping_s,
                "wait_s": self.wait_s}

    def load_state_dict(self, state: dict) -> None:
        if state.get("version") != self.STATE_VERSION:
            raise ValueError(f"map-side state of version {state.get('version')}; this dgslam reads version "
                             f"{self.STATE_VERSION}")
        self.mapper.load_state_dict(state["mapper"])  # spilled images are read from its store's folder: this run's
        self.infos = list(state["infos"])
        self.depth_bias = float(state["depth_bias"])
        self.size = int(state["size"])
        self.mapping_s = float(state["mapping_s"])
        self.wait_s = float(state["wait_s"])
