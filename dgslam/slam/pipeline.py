"""The DG-SLAM loop (paper Fig. 1): frames -> semantic prior -> front end -> motion mask -> fine tracking -> mapping.

Per frame (:meth:`DGSLAM.step`):

1. the semantic prior of the frame (``Frame.semantic`` if the loader set it, else the provider), united (with
   ``masks.every_frame``, once there is a keyframe) with the frame's motion mask from its constant-velocity
   predicted pose, passed to the front end as the frame's static mask;
2. the front end's coarse pose (DROID-style VO, :class:`dgslam.frontend.frontend.Frontend`); a new keyframe
   stops after its first BA round (``needs_mask``) and is completed with the keyframe's motion mask at that pose
   (depth warp over the last ``masks.window`` keyframes, united with the prior), used by its remaining BA rounds;
3. keyframes only: fine tracking against the map (:class:`dgslam.tracking.fine.FineTracker`), the refined pose
   (``tracking.fusion: evidence``: the point between coarse and fine that the map and flow residuals favour) written
   back into the front end (``apply(KeyframeUpdate)``; ``tracking.write_back: pin`` also holds it fixed in later BAs),
   then mapping (:class:`dgslam.mapping.mapper.Mapper`); with ``mapping.defer_until_kept`` a keyframe is mapped
   only once the front end's redundancy check at the next keyframe has kept it (dropped ones are never mapped).

At the end (:meth:`DGSLAM.finish`) the front end's final global BA (``frontend.global_ba``), the optional joint
refinement of keyframe poses and map (``mapping.final_refine_iters``) and the trajectory filler give every frame a
pose.
Without the front end (``frontend.enabled: false``) every frame is fine-tracked from a constant-velocity start and
every ``tracking.keyframe_every``-th frame is mapped.

Pipelining (``slam.pipelined``, dgslam/slam/worker.py): every change to the map (mapping a keyframe, a keyframe's
new pose or re-judged static mask) is a task of the mapping worker, run in submission order in a background thread;
the loop waits for the worker only where it reads the map: fine tracking of the next keyframe (and, without the
front end, of every frame), the end of the run, a failure. So on two cores the front end, the motion masks and the
loading of frames run while the previous keyframe is mapped, and the map goes through the same states as in the
sequential order (``slam.pipelined: false``, the tasks run at once): identical results.

The entry point takes :class:`dgslam.data.Frame` records, which carry no ground truth (structurally: the field does
not exist), so nothing here can see it. Deterministic for a config and seed (no sampling depends on timing).
"""
from __future__ import annotations

import dataclasses
import logging
import math
import time
import weakref
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Optional

import numpy as np
import torch

from dgslam.data.frame import Frame
from dgslam.frontend.frontend import KeyframeUpdate
from dgslam.geometry import se3
from dgslam.geometry.camera import Intrinsics
from dgslam.mapping.keyframe import MapKeyframe, downscale_images, downscale_intrinsics, downscale_static
from dgslam.mapping.mapper import Mapper, MappingStats
from dgslam.masks import MotionMaskGenerator
from dgslam.slam.coarse import ConstantVelocity
from dgslam.slam.retime import body_velocity, retime_depth
from dgslam.slam.config import SLAMConfig
from dgslam.slam.worker import MappingWorker
from dgslam.tracking.fine import FineTracker, TrackingResult
from dgslam.tracking.recovery import Relocaliser, depth_consistency, frame_usable, thumbnail
from dgslam.utils import packed
from dgslam.utils.threads import set_torch_threads, thread_plan

Tensor = torch.Tensor
log = logging.getLogger("dgslam.slam")


@dataclass
class KeyframeInfo:
    """What happened at one keyframe: its coarse pose, fine tracking (None = not run) and mapping."""

    frame_index: int
    timestamp: float
    coarse_pose: Tensor
    tracking: Optional[TrackingResult]
    mapping: MappingStats
    dynamic_fraction: float


@dataclass
class SLAMResult:
    """The run's estimate.

    timestamps ``[N]`` s and poses ``[N, 4, 4]`` float64 camera-to-world of every frame (after the final BA and the
    trajectory filler); keyframe_indices (positions in that list) and keyframe_poses ``[K, 4, 4]``; the mapper (map
    and the keyframes it was optimised on, with their poses and masks); per-keyframe records; seconds per stage.
    """

    timestamps: np.ndarray
    poses: np.ndarray
    keyframe_indices: list[int]
    keyframe_poses: np.ndarray
    mapper: Mapper
    keyframes: list[KeyframeInfo]
    dynamic_masks: dict[int, Tensor]
    timing: dict[str, float] = field(default_factory=dict)
    frames_lost: list[int] = field(default_factory=list)  # frames with no pose (tracking lost; not in ``poses``)
    losses: list[list[int]] = field(default_factory=list)  # [first, last] frame of each loss
    loss_times: list[list[float]] = field(default_factory=list)  # [first, last] time stamp (s) of each loss
    relocalisations: int = 0
    frames_skipped: list[int] = field(default_factory=list)  # frames dropped because their time stamp went back
    pose_check_failures: int = 0  # tracked poses that failed the consistency check


def crop_to_multiple(frame: Frame, multiple: int = 8) -> Frame:
    """Cut the right/bottom border so ``H, W`` are multiples of ``multiple`` (intrinsics keep cx, cy)."""
    H, W = frame.depth.shape
    h, w = H - H % multiple, W - W % multiple
    if (h, w) == (H, W):
        return frame
    intr = dataclasses.replace(frame.intrinsics, width=w, height=h)
    sem = None if frame.semantic is None else frame.semantic[:h, :w]
    return dataclasses.replace(frame, rgb=frame.rgb[:h, :w], depth=frame.depth[:h, :w], intrinsics=intr, semantic=sem)


class DGSLAM:
    """The SLAM system; feed frames with :meth:`step`, then call :meth:`finish`.

    Args:
        cfg: the whole run's config.
        intrinsics: the camera of the frames (after the loader's resize/crop); cropped here to multiples of 8.
        device: torch device of all the work.
        semantic: a :class:`dgslam.masks.semantic.SemanticProvider` (None = no prior besides ``Frame.semantic``).
        frontend_factory: builds the coarse tracker (tests may pass a stub); default the project's Frontend.
        spill_dir: where keyframe images beyond ``mapping.keyframes_in_memory`` are kept (None: a temporary folder).
    """

    def __init__(self, cfg: SLAMConfig, intrinsics: Intrinsics, device: torch.device, semantic=None,
                 frontend_factory: Optional[Callable] = None, spill_dir: Optional[str] = None):
        self.cfg = cfg
        self.device = device
        w, h = intrinsics.width - intrinsics.width % 8, intrinsics.height - intrinsics.height % 8
        self.intr = dataclasses.replace(intrinsics, width=w, height=h)
        self.semantic = semantic
        self.mask_gen = MotionMaskGenerator(cfg.masks, self.intr, device)
        self.spill_dir = spill_dir
        self.mapper = Mapper(cfg.mapping, cfg.render, downscale_intrinsics(self.intr, cfg.mapping.downscale), device,
                             spill_dir=spill_dir)
        self.tracker = FineTracker(cfg.tracking, cfg.render, downscale_intrinsics(self.intr, cfg.tracking.downscale), device)
        self.frontend = None
        if cfg.frontend.enabled:
            if frontend_factory is None:
                from dgslam.frontend.frontend import Frontend

                frontend_factory = Frontend
            self.frontend = frontend_factory(cfg.frontend, self.intr, device)
        self.cv = ConstantVelocity()
        self.timestamps: list[float] = []
        self.online_poses: list[Tensor] = []  # each frame's pose as known right after it was tracked
        self.position: dict[int, int] = {}  # Frame.index -> position in step order
        self.kf_order: list[int] = []  # Frame.index of the keyframes, in order
        self.kf_depth: dict[int, Tensor] = {}  # Frame.index -> full-resolution depth (mask windows)
        self.kf_grey: dict[int, Tensor] = {}  # Frame.index -> full-resolution grey levels (tracking-loss checks)
        self._grey: Optional[Tensor] = None  # the grey levels of the frame being stepped
        self.kf_pose: dict[int, Tensor] = {}  # Frame.index -> latest known camera-to-world pose
        self.dynamic_masks: dict[int, Tensor] = {}  # Frame.index -> [H, W] bool fused motion mask (True = dynamic)
        self.kf_age: dict[int, Tensor] = {}  # Frame.index -> [H, W] int64 label ages (MaskResult.age), for propagation
        self.keyframes: list[KeyframeInfo] = []
        self._pending = None  # mapping.defer_until_kept: (frame, rgb, depth, masks, coarse, tracking) of the newest keyframe
        self.timing = {"frontend": 0.0, "masks": 0.0, "tracking": 0.0, "mapping": 0.0, "finish": 0.0, "mapping_wait": 0.0}
        # threads (dgslam/utils/threads.py): this thread tracks, the worker (or this thread, sequential) maps
        self.threads = thread_plan(cfg.slam.tracking_threads, cfg.slam.mapping_threads)
        set_torch_threads(self.threads.tracking)
        self.worker = MappingWorker(cfg.slam.pipelined, self.threads.mapping)
        # the worker thread stops when this object goes away (or at interpreter exit) even if close() is never called
        weakref.finalize(self, self.worker.close, False)
        self.map_size = 0  # Gaussians after the last finished mapping task (readable while the worker runs)
        self.keyframes_made = 0  # keyframes registered so far (checkpoints are taken every output.checkpoint_every)
        # tracking loss (recovery): frames with no pose, loss intervals [first, last frame], relocalisations
        self.lost = False
        self.frames_lost: list[int] = []
        self.losses: list[list[int]] = []
        self.loss_times: list[list[float]] = []  # [first, last] time stamp (s) of each loss, as ``losses``
        self.relocalisations = 0
        self.pose_check_failures = 0  # tracked poses that failed the consistency check (then relocalised or lost)
        self._in_loss = False  # the last frame got no pose
        self.frames_skipped: list[int] = []  # frames whose time stamp did not advance
        self._last_seen: Optional[tuple[int, float]] = None  # (index, time stamp) of the last frame accepted
        self._reloc = Relocaliser(cfg.recovery)
        self._thumbs: dict[int, Tensor] = {}  # mapped keyframe -> thumbnail (relocalisation ranking)

    # ------------------------------------------------------------------ checkpoints (dgslam/slam/checkpoint.py)
    # what the mapping worker changes: pickled by the worker after the tasks submitted before the checkpoint
    _MAP_SIDE = ("mapper", "keyframes", "tracker", "map_size")
    # rebuilt by a resuming run, never pickled
    _REBUILT = ("cfg", "device", "semantic", "worker", "threads", "spill_dir")

    def checkpoint(self, commit: Callable[[bytes, bytes, set], None], store) -> None:
        """Take a checkpoint of the state after the frames stepped so far.

        The loop's side (front end, mask window, trajectory, random generators) is pickled now; the map's side is
        pickled by a mapping task queued behind the tasks already submitted, so it is the map those frames made.
        ``commit(main_bytes, map_bytes, blob_names)`` then runs on the worker (in order with the other tasks).
        ``store``: the :class:`dgslam.slam.checkpoint.BlobStore` large tensors go to.
        """
        from dgslam.slam import checkpoint as ck

        main = {k: v for k, v in self.__dict__.items() if k not in self._MAP_SIDE + self._REBUILT}
        main["frontend"] = None if self.frontend is None else self.frontend.state_dict()
        main["timing"] = dict(self.timing)
        main["_rng"] = (torch.get_rng_state(), np.random.get_state())
        # the per-frame histories as a few arrays (dgslam.utils.packed: the cost of a checkpoint must not grow with the run)
        main["online_poses"] = packed.pack_tensors(self.online_poses)
        main["position"] = packed.pack_int_dict(self.position)
        main["timestamps"] = np.asarray(self.timestamps, dtype=np.float64)
        token = store.begin()
        try:
            main_bytes, names = ck.dumps(main, store, token)
        except BaseException:
            store.end(token)
            raise

        def task():
            try:
                map_bytes, map_names = ck.dumps({k: self.__dict__[k] for k in self._MAP_SIDE}, store, token)
                commit(main_bytes, map_bytes, names | map_names)
            finally:
                store.end(token)

        self.worker.submit(task, name=f"checkpoint after {self.num_frames} frames")

    def restore(self, main_bytes: bytes, map_bytes: bytes, store) -> None:
        """Continue from a checkpoint (:meth:`checkpoint`'s two parts): this object's state becomes the one saved;
        the config, device, semantic provider and worker stay this object's own."""
        from dgslam.slam import checkpoint as ck

        self.worker.wait()
        main = ck.loads(main_bytes, store, self.device)
        rng_torch, rng_np = main.pop("_rng")
        main["online_poses"] = packed.unpack_tensors(main["online_poses"])
        main["position"] = packed.unpack_int_dict(main["position"])
        main["timestamps"] = [float(t) for t in np.asarray(main["timestamps"], dtype=np.float64).tolist()]
        frontend_state = main.pop("frontend")
        side = ck.loads(map_bytes, store, self.device)
        self.__dict__.update(main)
        if frontend_state is not None:
            self.frontend.load_state_dict(frontend_state)
        self.__dict__.update(side)
        if self.spill_dir is not None:  # spilled keyframe images are read from this run's folder
            self.mapper.keyframes.folder = Path(self.spill_dir)
        torch.set_rng_state(rng_torch)
        np.random.set_state(rng_np)

    # ------------------------------------------------------------------ helpers
    @property
    def num_frames(self) -> int:
        return len(self.timestamps)

    def _semantic(self, frame: Frame) -> Optional[Tensor]:
        if not self.cfg.masks.use_semantic:
            return None
        m = frame.semantic
        if m is None and self.semantic is not None:
            m = self.semantic.mask(frame.name, frame.rgb, frame.depth.shape)
        if m is None:
            return None
        return torch.as_tensor(np.ascontiguousarray(m), device=self.device).to(torch.bool)

    def _pose_of_kf(self, idx: int) -> Tensor:
        if self.frontend is not None and idx in self._frontend_keyframes():
            return torch.as_tensor(self.frontend.keyframe_pose(idx)).to(torch.float64).cpu()
        return self.kf_pose[idx]

    def _wait_for_map(self) -> int:
        """Block until the worker has run every submitted task (the map is then current); the number of Gaussians."""
        t0 = time.perf_counter()
        self.worker.wait()
        self.timing["mapping_wait"] += time.perf_counter() - t0
        return len(self.mapper)

    def sync(self) -> None:
        """Wait until the mapping worker has run every task submitted so far: ``self.mapper`` is then current (read
        the map mid-run only after this; :meth:`finish` does it itself)."""
        self._wait_for_map()

    def close(self, wait: bool = True) -> None:
        """Stop the mapping worker (after its queued tasks when ``wait``, else after the running one only)."""
        self.worker.close(wait=wait)

    def _frontend_keyframes(self) -> set[int]:
        return set(int(k) for k in self.frontend.keyframe_ids())

    def _predict_pose(self) -> Tensor:
        """Constant-velocity camera-to-world prediction for the next frame from the online poses ``[4, 4]``."""
        if len(self.online_poses) >= 2:
            return se3.extrapolate_constant_velocity(self.online_poses[-2], self.online_poses[-1])
        return self.online_poses[-1].clone()

    def _motion_mask(self, depth: Tensor, pose: Tensor, sem: Optional[Tensor], key: Optional[int] = None):
        t0 = time.perf_counter()
        window = [(self.kf_depth[p], self._pose_of_kf(p), self.kf_age[p]) for p in self.kf_order[-self.cfg.masks.window:]]
        res = self.mask_gen.keyframe_mask(depth, pose, window, sem, key=key)
        self.timing["masks"] += time.perf_counter() - t0
        return res

    # ------------------------------------------------------------------ one frame
    def step(self, frame: Frame) -> None:
        """Track one frame (and map it when it becomes a keyframe)."""
        if not isinstance(frame, Frame):
            raise TypeError(f"DGSLAM.step takes dgslam.data.Frame records, got {type(frame).__name__}")
        frame = crop_to_multiple(frame, 8)
        if (frame.intrinsics.width, frame.intrinsics.height) != (self.intr.width, self.intr.height):
            raise ValueError(
                f"frame {frame.index} ({frame.name}): {frame.intrinsics.width}x{frame.intrinsics.height} does not "
                f"match the run's {self.intr.width}x{self.intr.height}"
            )
        pos = self.num_frames
        if frame.index in self.position:
            raise ValueError(f"frame index {frame.index} ({frame.name}) was already tracked")
        if self._last_seen is not None and not float(frame.timestamp) > self._last_seen[1]:
            log.warning("frame %d (%s): time stamp %.6f is not after frame %d's %.6f: frame skipped", frame.index,
                        frame.name, frame.timestamp, self._last_seen[0], self._last_seen[1])
            self.frames_skipped.append(int(frame.index))
            return
        self._last_seen = (int(frame.index), float(frame.timestamp))
        self.position[frame.index] = pos
        frame = self._retime(frame)
        rgb = torch.from_numpy(np.ascontiguousarray(frame.rgb)).to(self.device, torch.float32).permute(2, 0, 1).contiguous()
        depth = torch.from_numpy(np.ascontiguousarray(frame.depth)).to(self.device, torch.float32)
        sem = self._semantic(frame)
        self._grey = rgb.mean(0)
        rc = self.cfg.recovery
        if rc.enabled:
            usable, why = frame_usable(rgb, depth, rc)
            if not usable:
                self._lose(frame, f"unusable frame: {why}", relocalise=False)
                return
            if self.lost:
                if not self._relocalise(pos, frame, rgb, depth, sem):
                    self._lose(frame, "not relocalised yet")
                else:
                    self._in_loss = False
                return
        if self.frontend is not None:
            self._step_frontend(pos, frame, rgb, depth, sem)
        else:
            self._step_constant_velocity(pos, frame, rgb, depth, sem)
        if frame.index in self.position:  # the frame got a pose
            self._in_loss = False

    # ------------------------------------------------------------------ tracking loss (dgslam/tracking/recovery.py)
    def _lose(self, frame: Frame, why: str, relocalise: bool = True) -> None:
        """``frame`` gets no pose: it is left out of the trajectory and counted in ``frames_lost`` (a run of such
        frames is one entry of ``losses``). ``relocalise``: its pose failed a check, so tracking is lost: the next
        usable frames go to the relocaliser (no tracking, no mapping) until one is matched. An unusable frame
        (``relocalise=False``) only has no pose: the next usable frame is tracked as usual, and checked."""
        self.position.pop(frame.index, None)
        self.frames_lost.append(int(frame.index))
        first = not self._in_loss
        if first:
            self.losses.append([int(frame.index), int(frame.index)])
            self.loss_times.append([float(frame.timestamp), float(frame.timestamp)])
        self.losses[-1][1] = int(frame.index)
        self.loss_times[-1][1] = float(frame.timestamp)
        self._in_loss = True
        if relocalise and not self.lost:
            self.lost = True
            log.warning("tracking lost at frame %d (%s, t=%.3f): %s; no poses and no mapping until relocalised",
                        frame.index, frame.name, frame.timestamp, why)
        elif first:
            log.warning("frame %d (%s, t=%.3f) has no pose: %s", frame.index, frame.name, frame.timestamp, why)
        else:
            log.debug("frame %d has no pose: %s", frame.index, why)

    def _lose_or_relocalise(self, pos: int, frame: Frame, rgb: Tensor, depth: Tensor, sem: Optional[Tensor],
                            why: str) -> None:
        """A tracked pose failed a check: try to relocalise this very frame; else it is lost."""
        log.warning("frame %d (%s): %s; relocalising", frame.index, frame.name, why)
        self.pose_check_failures += 1
        if not self._relocalise(pos, frame, rgb, depth, sem):
            self._lose(frame, why)

    def _check(self, frame: Frame, rgb: Tensor, depth: Tensor, sem: Optional[Tensor], pose: Tensor):
        """The consistency of a tracked pose with the last registered keyframe (None: nothing to check against)."""
        if not self.kf_order:
            return None
        k = self.kf_order[-1]
        if k not in self.kf_depth:
            return None
        t0 = time.perf_counter()
        chk = depth_consistency(depth, None if sem is None else ~sem, pose, self.kf_depth[k], ~self.dynamic_masks[k],
                                self._pose_of_kf(k), self.intr, self.intr, self.cfg.recovery, grey=rgb.mean(0),
                                ref_grey=self.kf_grey.get(k))
        self.timing["tracking"] += time.perf_counter() - t0
        log.debug("frame %d check against keyframe %d: %s", frame.index, k, chk)
        return chk

    def _relocalise(self, pos: int, frame: Frame, rgb: Tensor, depth: Tensor, sem: Optional[Tensor]) -> bool:
        """While lost: match the frame against the mapped keyframes (:class:`Relocaliser`); on a confirmed match
        the front end (or the motion model) starts again from the pose, the frame becomes a keyframe and is mapped."""
        rc = self.cfg.recovery
        t0 = time.perf_counter()
        self._wait_for_map()
        mapper = self.mapper
        if not mapper.order:
            return False
        for k in mapper.order:
            if k not in self._thumbs:
                self._thumbs[k] = thumbnail(mapper.keyframes[k].rgb, rc.thumbnail)
        static = torch.ones_like(depth, dtype=torch.bool) if sem is None else ~sem
        r, d, s = downscale_images(rgb, depth, static, self.cfg.mapping.downscale)
        best = None
        last_good = self.kf_order[-1] if self.kf_order and self.kf_order[-1] in mapper.keyframes else None
        for k in self._reloc.rank(r, {q: self._thumbs[q] for q in mapper.order}, always=last_good):
            kf = mapper.keyframes[k]
            m = self._reloc.match(r, d, s, kf.rgb, kf.depth, kf.static, kf.pose_c2w, mapper.intr, seed=int(frame.index))
            if m is None:
                continue
            pose, inliers = m
            chk = depth_consistency(d, s, pose, kf.depth, kf.static, kf.pose_c2w, mapper.intr, mapper.intr, rc,
                                    grey=r.mean(0), ref_grey=kf.rgb.mean(0))
            log.debug("frame %d against keyframe %d: %d inliers, %s", frame.index, k, inliers, chk)
            if chk.passes(rc, rc.confirm_consistent) and (best is None or chk.consistent > best[3].consistent):
                best = (pose, k, inliers, chk)
        self.timing["tracking"] += time.perf_counter() - t0
        if best is None:
            return False
        pose, k, inliers, chk = best
        tracking = None
        if self.cfg.tracking.enabled:
            tracking = self._fine(frame.index, rgb, depth, static, pose)
            if tracking.refined:
                pose = tracking.pose_c2w
        self.lost = False
        self.relocalisations += 1
        log.warning("relocalised at frame %d (%s) against keyframe %d: %d inlier matches, %s%s; tracking and mapping "
                    "resume", frame.index, frame.name, k, inliers, chk,
                    ", refined against the map" if tracking is not None and tracking.refined else "")
        self.position[frame.index] = pos
        self.timestamps.append(float(frame.timestamp))
        self.online_poses.append(pose.cpu())  # host-side history (a no-op on the CPU)
        res = self._motion_mask(depth, pose, sem, key=frame.index)
        if self.frontend is not None:
            self._settle_pending()
            self.frontend.relocalise(frame, pose, ~res.fused)
            self._sync_frontend_poses()
        else:
            self.cv = ConstantVelocity()
            self.cv.update(pose)
        self._register(frame, depth, res, pose)
        self._map(frame, rgb, depth, res, pose, pose.clone(), tracking)
        return True

    def _retime(self, frame: Frame) -> Frame:
        """``data.retime_depth``: the frame's depth moved to its colour instant (dgslam.slam.retime)."""
        if (not self.cfg.data.retime_depth or frame.depth_timestamp is None or len(self.online_poses) < 2
                or self.timestamps[-1] <= self.timestamps[-2]):
            return frame
        dt = float(frame.depth_timestamp) - float(frame.timestamp)
        if abs(dt) < 1e-6:
            return frame
        t0 = time.perf_counter()
        vel = body_velocity(self.online_poses[-2], self.online_poses[-1], self.timestamps[-1] - self.timestamps[-2])
        depth = retime_depth(torch.from_numpy(np.ascontiguousarray(frame.depth)), self.intr, vel, dt).numpy()
        self.timing["frontend"] += time.perf_counter() - t0
        return dataclasses.replace(frame, depth=depth)

    def _step_frontend(self, pos: int, frame: Frame, rgb: Tensor, depth: Tensor, sem: Optional[Tensor]) -> None:
        t0, m0 = time.perf_counter(), self.timing["masks"]
        static0 = None if sem is None else ~sem
        if self.cfg.masks.every_frame and self.kf_order:
            # the frame's own motion mask from its predicted pose: the front end's pose-only BA of a non-keyframe
            # (and a new keyframe's first BA round) then ignores objects that moved into parts of the image the
            # keyframe's mask called static
            pred = self._predict_pose()
            res0 = self._motion_mask(depth, pred, sem)
            static0 = ~res0.fused
            # the keyframe this frame will be placed against, re-judged with the frame as a later view: what has moved
            # away since the keyframe was made leaves its cells (the first keyframe has no other way to get a mask)
            self._refresh_masks(depth, pred, res0, keyframes=self.kf_order[-1:])
        rc = self.cfg.recovery
        tr = self.frontend.track(frame, static0, undoable=rc.enabled)
        kf_mask = None
        if tr.needs_mask:  # a new keyframe after its first BA round: its motion mask at that pose, for the rest
            kf_mask = self._motion_mask(depth, tr.pose_c2w, sem, key=frame.index)
            tr = self.frontend.complete_keyframe(frame.index, ~kf_mask.fused)
        self.timing["frontend"] += time.perf_counter() - t0 - (self.timing["masks"] - m0)
        pose = torch.as_tensor(tr.pose_c2w).to(torch.float64).cpu()
        if rc.enabled and self.kf_order:
            chk = self._check(frame, rgb, depth, sem, pose)
            if chk is not None and not chk.passes(rc, small_overlap=True):
                self.frontend.undo_last()
                self._lose_or_relocalise(pos, frame, rgb, depth, sem,
                                         f"pose inconsistent with keyframe {self.kf_order[-1]} ({chk})")
                return
        self.timestamps.append(float(frame.timestamp))
        self.online_poses.append(pose.cpu())  # host-side history (a no-op on the CPU)
        if not tr.is_keyframe:
            return
        # the previous admitted keyframe is mapped now that the front end has judged it (kept or dropped as redundant)
        self._settle_pending()
        res = kf_mask if kf_mask is not None else self._motion_mask(depth, pose, sem, key=frame.index)
        coarse = pose.clone()
        tracking = None
        if self.cfg.tracking.enabled and self._wait_for_map() > 0:
            tracking = self._fine(frame.index, rgb, depth, ~res.fused, pose)
            if rc.enabled and tracking.reliable_fraction < rc.min_fine_reliable and self.kf_order:
                self.frontend.undo_last()
                self.timestamps.pop()
                self.online_poses.pop()
                self._lose_or_relocalise(pos, frame, rgb, depth, sem, f"fine tracking found {100 * tracking.reliable_fraction:.1f} % of the image reliable "
                                  f"against the map (< recovery.min_fine_reliable)")
                return
            if tracking.refined and self.cfg.tracking.fusion == "evidence":
                self._fuse(frame.index, coarse, tracking)
            if tracking.refined:
                pose = tracking.pose_c2w
                self.frontend.apply(KeyframeUpdate(frame.index, pose_c2w=pose))
                if (self.cfg.tracking.write_back == "pin"
                        and tracking.reliable_fraction >= self.cfg.tracking.pin_min_reliable):
                    self.frontend._pin_keyframe(frame.index)  # private until tracking.write_back=pin is removed
                self.online_poses[-1] = pose.cpu()
                # the depth-warp mask again from the refined pose (as the constant-velocity path does): it is what
                # the map and the front end's later bundle adjustments of this keyframe see
                res = self._motion_mask(depth, pose, sem, key=frame.index)
                self.frontend.apply(KeyframeUpdate(frame.index, static=~res.fused))
        if self.cfg.mapping.defer_until_kept:
            self._register(frame, depth, res, pose)
            self._pending = (frame, rgb, depth, res, coarse, tracking)
            return
        self._sync_frontend_poses()
        self._register(frame, depth, res, pose)
        self._map(frame, rgb, depth, res, pose, coarse, tracking)

    def _sync_frontend_poses(self) -> None:
        """Earlier keyframes still in the front end's window may have moved in its BA: map with their latest poses."""
        live = self._frontend_keyframes()
        moved = {}
        for k in self.kf_order:
            if k in live:
                self.kf_pose[k] = torch.as_tensor(self.frontend.keyframe_pose(k)).to(torch.float64).cpu()
                moved[k] = self.kf_pose[k]
        if moved:
            self.worker.submit(self._update_poses_task, moved, name="update keyframe poses")

    def _update_poses_task(self, poses: dict[int, Tensor]) -> None:
        for k, P in poses.items():
            self.mapper.update_pose(k, P)

    def _settle_pending(self) -> None:
        """``mapping.defer_until_kept``: map the pending keyframe if the front end kept it, else forget it (its pose
        follows the keyframe it was merged into; its mask leaves the mask window)."""
        if self._pending is None:
            return
        frame, rgb, depth, res, coarse, tracking = self._pending
        self._pending = None
        k = frame.index
        if k not in set(int(i) for i in self.frontend.all_keyframe_ids()):
            self.kf_order.remove(k)
            for d in (self.kf_depth, self.kf_grey, self.kf_pose, self.dynamic_masks, self.kf_age):
                d.pop(k, None)
            return
        self._sync_frontend_poses()
        self._map(frame, rgb, depth, res, self.kf_pose[k], coarse, tracking)

    def _step_constant_velocity(self, pos: int, frame: Frame, rgb: Tensor, depth: Tensor, sem: Optional[Tensor]) -> None:
        coarse = self.cv.predict()
        pose = coarse
        res = self._motion_mask(depth, coarse, sem)
        tracking = None
        if self.cfg.tracking.enabled and self._wait_for_map() > 0:
            tracking = self._fine(frame.index, rgb, depth, ~res.fused, coarse)
            pose = tracking.pose_c2w
        if self.cfg.recovery.enabled:
            chk = self._check(frame, rgb, depth, sem, pose)
            if chk is not None and not chk.passes(self.cfg.recovery, small_overlap=True):
                self._lose_or_relocalise(pos, frame, rgb, depth, sem,
                                         f"pose inconsistent with keyframe {self.kf_order[-1]} ({chk})")
                return
        self.cv.update(pose)
        self.timestamps.append(float(frame.timestamp))
        self.online_poses.append(pose.cpu())  # host-side history (a no-op on the CPU)
        if pos % max(1, self.cfg.tracking.keyframe_every) == 0:
            if tracking is not None and tracking.refined:
                res = self._motion_mask(depth, pose, sem)
            self._register(frame, depth, res, pose)
            self._map(frame, rgb, depth, res, pose, coarse, tracking)

    def _fine(self, index: int, rgb: Tensor, depth: Tensor, static: Tensor, pose: Tensor) -> TrackingResult:
        t0 = time.perf_counter()
        r, d, s = downscale_images(rgb, depth, static, self.cfg.tracking.downscale)
        out = self.tracker.track(self.mapper.gmap, r, d, s, pose, frame_index=index, exposure=self._last_exposure())
        self.timing["tracking"] += time.perf_counter() - t0
        return out

    def _fuse(self, index: int, coarse: Tensor, tracking: TrackingResult) -> None:
        """``tracking.fusion: evidence``: follow the fine pose along the geodesic from the coarse one (t = 0) to it
        (t = 1) as far as the front end's flow evidence allows: the largest ``t`` of ``0, 1/n, ..., 1`` at which the
        keyframe's weighted flow residual (Frontend.flow_cost) is at most ``1 + tracking.fusion_flow_tolerance`` times
        its value at the coarse pose and the map cost is below its coarse value. Sets ``tracking.fusion_t``."""
        cfg = self.cfg.tracking
        t0 = time.perf_counter()
        fine = tracking.pose_c2w
        xi = se3.se3_log(fine @ se3.inverse(coarse))  # left increment, world frame: P(t) = exp(t xi) coarse
        f0 = self.frontend.flow_cost(index, coarse)
        best_t = 1.0  # no flow evidence on this keyframe: the map decides
        if math.isfinite(f0) and f0 > 0:
            m0 = self.tracker.cost(self.mapper.gmap, coarse, tracking.exposure)
            n = max(1, cfg.fusion_steps)
            best_t = 0.0
            for i in range(n, 0, -1):  # from the fine pose back towards the coarse one
                t = i / n
                P = fine if i == n else se3.orthonormalize(se3.se3_exp(t * xi) @ coarse)
                if (self.frontend.flow_cost(index, P) <= (1.0 + cfg.fusion_flow_tolerance) * f0
                        and self.tracker.cost(self.mapper.gmap, P, tracking.exposure) < m0):
                    best_t = t
                    break
        tracking.fusion_t = best_t
        if best_t < 1.0:
            tracking.pose_c2w = coarse.clone() if best_t == 0.0 else se3.orthonormalize(se3.se3_exp(best_t * xi) @ coarse)
        self.timing["tracking"] += time.perf_counter() - t0

    def _refresh_masks(self, depth: Tensor, pose: Tensor, masks, keyframes: Optional[list[int]] = None) -> None:
        """``masks.refresh_previous``: re-judge the last ``masks.window`` keyframes with the new keyframe as a later
        associated keyframe (the depth warp is symmetric in time: a point of keyframe p in front of what the new
        keyframe sees moved too). The first keyframe, which had no window, gets its depth-warp mask this way. Masks only
        grow (the old one is kept inside the new); the front end's later BAs and the mapper's window use the result."""
        if not (self.cfg.masks.refresh_previous and self.cfg.masks.use_depth_warp):
            return
        t0 = time.perf_counter()
        recent = self.kf_order[-self.cfg.masks.window:]
        live = self._frontend_keyframes() if self.frontend is not None else set()
        new_entry = (depth, pose, masks.age)
        for p in (recent if keyframes is None else keyframes):
            others = [(self.kf_depth[q], self._pose_of_kf(q), self.kf_age[q]) for q in recent if q != p]
            res = self.mask_gen.keyframe_mask(self.kf_depth[p], self._pose_of_kf(p), others + [new_entry], key=p)
            grown = res.fused | self.dynamic_masks[p]
            if torch.equal(grown, self.dynamic_masks[p]):
                continue
            self.dynamic_masks[p] = grown
            old = self.kf_age[p]
            self.kf_age[p] = torch.where((old >= 0) & ((res.age < 0) | (old < res.age)), old, res.age)
            if p in live:
                self.frontend.apply(KeyframeUpdate(p, static=~grown))
            self.worker.submit(self.mapper.update_static, p, downscale_static(~grown, self.cfg.mapping.downscale),
                               name=f"update static mask of keyframe {p}")
        self.timing["masks"] += time.perf_counter() - t0

    def _register(self, frame, depth: Tensor, masks, pose: Tensor) -> None:
        """A new keyframe joins the mask window (its depth, pose, mask and label ages); earlier masks are re-judged."""
        self._refresh_masks(depth, pose, masks)
        k = frame.index
        self.keyframes_made += 1
        self.kf_order.append(k)
        self.kf_depth[k] = depth
        self.kf_grey[k] = self._grey
        self.kf_pose[k] = pose
        self.dynamic_masks[k] = masks.fused
        self.kf_age[k] = masks.age
        # only the last masks.window keyframes' depths and label ages are needed for later masks (one more is kept: a
        # pending keyframe the front end drops brings an older one back into the window)
        for p in self.kf_order[: -self.cfg.masks.window - 1]:
            self.kf_depth.pop(p, None)
            self.kf_grey.pop(p, None)
            self.kf_age.pop(p, None)

    def _map(self, frame, rgb, depth, masks, pose, coarse, tracking) -> None:
        """Map a registered keyframe with its latest motion mask (re-judged since it was registered): a worker task
        (its inputs are taken now; later mask or pose changes are tasks queued behind it)."""
        self.worker.submit(self._map_task, frame.index, float(frame.timestamp), rgb, depth, self.dynamic_masks[frame.index],
                           pose, coarse, tracking, name=f"map keyframe {frame.index}")

    def _map_task(self, k: int, timestamp: float, rgb: Tensor, depth: Tensor, dynamic: Tensor, pose: Tensor,
                  coarse: Tensor, tracking: Optional[TrackingResult]) -> None:
        """Mapping of keyframe ``k`` and the map's depth bias there (the worker's side of :meth:`_map`)."""
        t0 = time.perf_counter()
        r, d, s = downscale_images(rgb, depth, ~dynamic, self.cfg.mapping.downscale)
        exposure = tracking.exposure if (tracking is not None and tracking.refined) else self._last_exposure()
        stats = self.mapper.map_keyframe(MapKeyframe(k, r, d, s, pose, exposure=exposure))
        if self.cfg.tracking.enabled and self.cfg.tracking.depth_bias_correction:
            _, dt_, st_ = downscale_images(rgb, depth, ~dynamic, self.cfg.tracking.downscale)
            self.tracker.depth_bias = self.tracker.measure_depth_bias(self.mapper.gmap, dt_, st_, pose)
        self.keyframes.append(KeyframeInfo(k, timestamp, coarse, tracking, stats, float(dynamic.float().mean())))
        self.map_size = len(self.mapper)
        self.timing["mapping"] += time.perf_counter() - t0

    def _last_exposure(self) -> tuple[float, float]:
        """The affine brightness ``(a, b)`` of the last mapped keyframe (the start of the next frame's)."""
        return self.mapper.exposure(self.mapper.order[-1]) if self.mapper.order else (0.0, 0.0)

    # ------------------------------------------------------------------ the end
    def _final_refine(self) -> None:
        """``mapping.final_refine_iters``: poses and map refined jointly over every mapped keyframe the front end kept
        (dgslam.mapping.mapper.Mapper.refine_jointly); the refined poses go back into the front end."""
        m = self.cfg.mapping
        if self.frontend is not None:
            self._sync_frontend_poses()
            ids = [k for k in self.kf_order if k in set(int(i) for i in self.frontend.all_keyframe_ids())]
        else:
            ids = list(self.kf_order)
        self._wait_for_map()
        poses = self.mapper.refine_jointly(ids, m.final_refine_iters, m.final_refine_lr_translation,
                                           m.final_refine_lr_rotation)
        for k, P in poses.items():
            self.kf_pose[k] = P
            if self.frontend is not None:
                self.frontend.apply(KeyframeUpdate(k, pose_c2w=P))
            else:
                self.online_poses[self.position[k]] = P.cpu()
        log.info("final refinement: %d keyframe poses refined jointly with the map (%d iterations)", len(poses),
                 m.final_refine_iters)

    def current_trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        """(timestamps ``[n]``, poses ``[n, 4, 4]``) of the frames tracked so far, as known online."""
        if not self.online_poses:
            return np.zeros(0), np.zeros((0, 4, 4))
        return np.asarray(self.timestamps), torch.stack(self.online_poses).numpy()

    def finish(self, frames: Optional[Iterable[Frame]] = None) -> SLAMResult:
        """Final global BA and trajectory filler (front end), then the result.

        ``frames``: the sequence's frames again (in order); with ``frontend.refill`` every non-keyframe is then re-placed
        against its keyframe's final pose and mask (:meth:`dgslam.frontend.frontend.Frontend.finish`).
        """
        if self.num_frames == 0:
            raise ValueError("DGSLAM.finish: no frames were tracked")
        if self._pending is not None:  # the newest keyframe: kept (nothing after it can make it redundant)
            self._settle_pending()
        t0 = time.perf_counter()
        # the front end's global BA and trajectory filler do not read the map: they run while the worker maps the
        # last keyframes (the joint refinement, which does, waits for it)
        if self.cfg.mapping.final_refine_iters > 0:
            if self.frontend is not None:  # the joint refinement starts from the global BA's poses (finish skips it then)
                self.frontend._global_ba_once()
            self._final_refine()
        if self.frontend is not None:
            refill = frames is not None and self.cfg.frontend.refill

            def own_static(frame: Frame):
                sem = self._semantic(frame)
                return None if sem is None else ~sem

            threads = self.cfg.slam.refill_threads or (self.threads.tracking + self.threads.mapping)
            final, n = self.frontend.finish((crop_to_multiple(f, 8) for f in frames) if refill else None, own_static,
                                            threads)
            if refill:
                log.info("trajectory filler: %d frames re-placed against their keyframes' final poses and masks", n)
            poses = torch.as_tensor(final).to(torch.float64).cpu().numpy()
            if poses.shape != (self.num_frames, 4, 4):
                raise RuntimeError(f"the front end's finish() gave {poses.shape}, expected ({self.num_frames}, 4, 4)")
        else:
            poses = torch.stack(self.online_poses).numpy()
        self._wait_for_map()
        self.close()
        self.timing["finish"] += time.perf_counter() - t0
        kf_idx = [self.position[k] for k in self.kf_order]
        return SLAMResult(
            timestamps=np.asarray(self.timestamps), poses=poses, keyframe_indices=kf_idx,
            keyframe_poses=poses[kf_idx] if kf_idx else np.zeros((0, 4, 4)), mapper=self.mapper,
            keyframes=self.keyframes, dynamic_masks=self.dynamic_masks, timing=dict(self.timing),
            frames_lost=list(self.frames_lost), losses=[list(x) for x in self.losses],
            loss_times=[list(x) for x in self.loss_times],
            relocalisations=self.relocalisations, frames_skipped=list(self.frames_skipped),
            pose_check_failures=self.pose_check_failures,
        )

    def loss_summary(self) -> dict:
        """``metrics.json``'s tracking-loss counts so far."""
        return {"frames_lost": len(self.frames_lost), "relocalisations": self.relocalisations,
                "losses": [list(x) for x in self.losses], "lost_now": self.lost,
                "pose_check_failures": self.pose_check_failures,
                "frames_skipped": len(self.frames_skipped)}


def run_pipeline(frames: Iterable[Frame], intrinsics: Intrinsics, cfg: SLAMConfig, device: torch.device,
                 semantic=None, on_frame: Optional[Callable[[DGSLAM], None]] = None, **kw) -> SLAMResult:
    """Run DG-SLAM over ``frames`` (an iterable of :class:`Frame`, which hold no ground truth) and return the result.

    ``on_frame(slam)`` is called after every frame (progress bars, periodic writes).
    """
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed % (2**32))
    slam = DGSLAM(cfg, intrinsics, device, semantic, **kw)
    try:
        for frame in frames:
            slam.step(frame)
            if on_frame is not None:
                on_frame(slam)
        return slam.finish()
    finally:
        slam.close(wait=False)
