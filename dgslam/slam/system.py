"""The DG-SLAM loop (paper Fig. 1): frames -> semantic prior -> coarse tracking -> motion mask -> fine tracking ->
mapping. One frame's walk (:meth:`DGSLAM.step`) only goes down: each part is called with values and returns values.

Per frame:

1. :class:`~dgslam.slam.frame_input.FrameInputs` checks and converts it (crop to multiples of 8, depth moved to the
   colour instant, the semantic prior);
2. with ``recovery.enabled``: an unusable frame gets no pose; while tracking is lost the frame goes to the
   relocalisation search instead (:mod:`dgslam.slam.recovery`);
3. the coarse tracker (:class:`~dgslam.frontend.interface.CoarseTracker`: the DROID-style front end, or the
   constant-velocity model with ``frontend.enabled: false``) places it; a new keyframe stops after its first BA
   round for its motion mask (the depth warp over the last ``masks.window`` keyframes united with the prior; paper
   eqs. (5)-(7), :mod:`dgslam.slam.masking`), which its remaining rounds use (``complete_keyframe``);
4. the pose is checked against the last keyframe (recovery); a failure undoes the frame in the tracker and
   relocalises or loses it;
5. keyframes (every frame without the front end): the hybrid pose optimisation (:mod:`dgslam.tracking.hybrid`,
   paper 3.3) and, with ``geometry.model``, the alignment to the static depth (:mod:`dgslam.tracking.geometric`); an
   accepted pose goes back into the tracker as a keyframe update with the mask taken again at that pose;
6. keyframes: the registry takes the keyframe (earlier masks re-judged with it, ``masks.refresh_previous``) and the
   map side gets its tasks: the window poses the BA moved, the grown masks, the keyframe to map
   (:mod:`dgslam.slam.map_side`, run in order by the mapping worker, ``slam.pipelined``).

Each datum has one owner: the front end the poses and 1/8-grid state of its window's keyframes; the loop's
:class:`~dgslam.slam.keyframes.KeyframeRegistry` the full-resolution keyframe records; the map side the map, its
keyframe copies, exposures and depth bias. Pipelined or sequential: identical results. :meth:`DGSLAM.finish` gives
every frame a pose (the final global BA and filler). No ground truth reaches here. Deterministic for a config and seed.
"""
from __future__ import annotations

import logging
import time
from typing import Callable, Iterable, Optional

import numpy as np
import torch

from dgslam.data.frame import Frame
from dgslam.frontend.frontend import Frontend
from dgslam.frontend.interface import CoarseTracker, KeyframeUpdate
from dgslam.geometry.camera import Intrinsics
from dgslam.mapping.keyframe import downscale_intrinsics
from dgslam.masks.generator import MaskResult
from dgslam.slam import checkpoint as ck
from dgslam.slam.coarse import ConstantVelocityTracker
from dgslam.slam.config import SLAMConfig
from dgslam.slam.frame_input import FrameInput, FrameInputs, cropped_intrinsics
from dgslam.slam.keyframes import KeyframeRegistry, LoopKeyframe
from dgslam.slam.map_side import CheckpointTask, MapKeyframeTask, MapSide, MapView, PosesTask, ReadTask, StaticTask
from dgslam.slam.masking import MaskStage
from dgslam.slam.recovery import LossLog, RecoveryController
from dgslam.slam.result import SLAMResult
from dgslam.slam.trajectory import OnlineTrajectory
from dgslam.tracking.fine import FineTracker, TrackingResult
from dgslam.tracking.geometric import GeometricRefiner
from dgslam.tracking.hybrid import HybridRefiner, Refined
from dgslam.utils.threads import set_torch_threads, thread_plan

Tensor = torch.Tensor
log = logging.getLogger("dgslam.slam")

STATE_VERSION = 1  # the loop's checkpoint layout (:meth:`DGSLAM.state_dict`); the map side has its own


class DGSLAM:
    """The SLAM system; feed frames with :meth:`step`, then call :meth:`finish`.

    Args:
        cfg: the whole run's config.
        intrinsics: the camera of the frames (after the loader's resize/crop); cropped here to multiples of 8.
        device: torch device of all the work.
        semantic: a :class:`dgslam.masks.semantic.SemanticProvider` (None = no prior besides ``Frame.semantic``).
        frontend_factory: builds the coarse tracker (tests may pass a stub); default the project's Frontend.
        spill_dir: where keyframe images beyond ``mapping.keyframes_in_memory`` are kept (None: a temporary folder).
        readout_ms: ``data.readout_ms`` resolved for the sequence (None: the config's; auto there means 0).
    """

    def __init__(self, cfg: SLAMConfig, intrinsics: Intrinsics, device: torch.device, semantic=None,
                 frontend_factory: Optional[Callable] = None, spill_dir: Optional[str] = None,
                 readout_ms: Optional[float] = None):
        self.cfg = cfg
        self.device = device
        self.intr = cropped_intrinsics(intrinsics)
        # threads (dgslam/utils/threads.py): this thread tracks, the worker (or this thread, sequential) maps
        self.threads = thread_plan(cfg.slam.tracking_threads, cfg.slam.mapping_threads)
        readout = cfg.data.readout_ms if readout_ms is None else readout_ms
        self.inputs = FrameInputs(self.intr, device, cfg.masks.use_semantic, semantic, cfg.data.retime_depth,
                                  0.0 if readout == "auto" else float(readout) / 1000.0, cfg.data.velocity_span)
        self.trajectory = OnlineTrajectory()
        self.keyframes = KeyframeRegistry(cfg.masks.window)
        self.masks = MaskStage(cfg.masks, self.intr, device)
        fine = FineTracker(cfg.tracking, cfg.render, downscale_intrinsics(self.intr, cfg.tracking.downscale), device)
        self.refiner = HybridRefiner(cfg.tracking, fine)
        self.geometry = GeometricRefiner(cfg.geometry, cfg.tracking, cfg.render, self.intr)
        self.map = MapSide(cfg, downscale_intrinsics(self.intr, cfg.mapping.downscale), device, self.threads.mapping,
                           fine, spill_dir)
        if cfg.frontend.enabled:
            self.coarse: CoarseTracker = (frontend_factory or Frontend)(cfg.frontend, self.intr, device)
        else:
            self.coarse = ConstantVelocityTracker(cfg.tracking.keyframe_every)
        set_torch_threads(self.threads.tracking)
        self.recovery = RecoveryController(cfg.recovery, self.intr, cfg.mapping.downscale)
        self.losses = LossLog()
        self.keyframes_made = 0  # keyframes registered so far (checkpoints are taken every output.checkpoint_every)
        self.frontend_s = 0.0
        self.finish_s = 0.0

    # ------------------------------------------------------------------ one frame
    def step(self, frame: Frame) -> None:
        """Track one frame (and map it when it becomes a keyframe)."""
        inp = self.inputs.prepare(frame, self.trajectory)
        if inp is None:
            return
        if self.recovery.enabled:
            usable, why = self.recovery.usable(inp)
            if not usable:
                self.losses.lose(inp, f"unusable frame: {why}", relocalise=False)
                return
            if self.losses.lost:
                if self._relocalise(inp):
                    self.losses.tracked()
                else:
                    self.losses.lose(inp, "not relocalised yet")
                return
        self._track(inp)
        if self.trajectory.has(inp.index):  # the frame got a pose
            self.losses.tracked()

    def _track(self, inp: FrameInput) -> None:
        tr, rc = self.coarse, self.cfg.recovery
        t0, m0 = time.perf_counter(), self.masks.seconds
        coarse = tr.track(inp.frame, inp.static_prior, undoable=rc.enabled)
        self.keyframes.observe(coarse.window)
        masks: Optional[MaskResult] = None
        if coarse.needs_mask:  # a new keyframe after its first BA round: its mask for the remaining rounds
            masks = self.masks.keyframe_mask(inp, coarse.pose_c2w, self.keyframes)
            coarse = tr.complete_keyframe(inp.index, ~masks.fused)
            self.keyframes.observe(coarse.window)
        self.frontend_s += time.perf_counter() - t0 - (self.masks.seconds - m0)
        pose = coarse.pose_c2w
        if tr.checks_coarse_pose and rc.enabled:
            why = self._inconsistent(inp, pose)
            if why is not None:
                self._reject(inp, why, undo=True)
                return
        refined: Optional[Refined] = None
        if coarse.is_keyframe or tr.fine_every_frame:
            if masks is None:
                masks = self.masks.keyframe_mask(inp, pose, self.keyframes)
            view = self.map.view() if self.cfg.tracking.enabled else None
            if view is not None and view.size > 0:
                refined = self.refiner.refine(inp.index, inp.rgb, inp.depth, ~masks.fused, pose, view.gmap,
                                              view.exposure, view.depth_bias, tr.flow_cost)
                frac = refined.tracking.reliable_fraction
                if tr.checks_coarse_pose and rc.enabled and frac < rc.min_fine_reliable and len(self.keyframes):
                    self._reject(inp, f"fine tracking found {100 * frac:.1f} % of the image reliable against the map "
                                      f"(< recovery.min_fine_reliable)", undo=True)
                    return
                pose = refined.pose
            if self.geometry.enabled:  # translation from depth (dgslam/tracking/geometric.py)
                refined = self.geometry.refine(inp.index, inp.depth, ~masks.fused, pose, refined,
                                               *(() if view is None else (view.gmap, view.depth_bias)),
                                               keyframes=self.keyframes.depth_views(self.cfg.geometry.keyframes))
                pose = pose if refined is None else refined.pose
        if not tr.checks_coarse_pose and rc.enabled:
            why = self._inconsistent(inp, pose)
            if why is not None:
                self._reject(inp, why, undo=False)
                return
        tr.commit(inp.index, pose)
        self.trajectory.commit(inp.index, inp.timestamp, pose)
        if not coarse.is_keyframe:
            return
        tracking = None if refined is None else refined.tracking
        if refined is not None and refined.write_back:
            # the mask again from the accepted pose: what the map and the tracker's later BAs of this keyframe see
            masks = self.masks.keyframe_mask(inp, pose, self.keyframes)
            tr.apply(KeyframeUpdate(inp.index, pose_c2w=pose, static=~masks.fused, prior_info=refined.prior_info))
            self.keyframes.forget_live(inp.index)
        self._add_keyframe(inp, pose, coarse.pose_c2w.clone(), masks, tracking)

    def _add_keyframe(self, inp: FrameInput, pose: Tensor, coarse: Tensor, masks: MaskResult,
                      tracking: Optional[TrackingResult]) -> None:
        """The keyframe joins the registry (earlier masks re-judged with it) and the map side gets its tasks."""
        tasks: list = [PosesTask(self.keyframes.settle())]
        for r in self.masks.refresh(inp.depth, pose, masks, self.keyframes):
            if r.index in self.keyframes.live:
                self.coarse.apply(KeyframeUpdate(r.index, static=~r.dynamic))
            tasks.append(StaticTask(r.index, r.dynamic))
        self.keyframes_made += 1
        self.keyframes.add(LoopKeyframe(inp.index, pose, masks.fused, inp.depth, inp.grey, masks.age))
        self.geometry.integrate(inp.depth, ~masks.fused, pose)
        tasks.append(MapKeyframeTask(inp.index, inp.timestamp, inp.rgb, inp.depth, masks.fused, pose, coarse,
                                     tracking))
        self.map.submit_all(tasks)

    # ------------------------------------------------------------------ tracking loss
    def _inconsistent(self, inp: FrameInput, pose: Tensor) -> Optional[str]:
        """Why camera-to-world ``pose`` fails the check against the last keyframe (None: it passes, or there is
        no keyframe yet)."""
        chk = self.recovery.check(inp, pose, self.keyframes)
        return None if self.recovery.passes(chk) else f"pose inconsistent with keyframe {self.keyframes.order[-1]} ({chk})"

    def _reject(self, inp: FrameInput, why: str, undo: bool) -> None:
        """A tracked pose failed a check: the frame is undone in the coarse tracker (``undo``), then relocalised
        or lost."""
        if undo:
            self.keyframes.observe(self.coarse.undo_last())
        self._lose_or_relocalise(inp, why)

    def _lose_or_relocalise(self, inp: FrameInput, why: str) -> None:
        """A tracked pose failed a check: try to relocalise this very frame; else it is lost."""
        log.warning("frame %d (%s): %s; relocalising", inp.index, inp.frame.name, why)
        self.losses.check_failed()
        if not self._relocalise(inp):
            self.losses.lose(inp, why)

    def _relocalise(self, inp: FrameInput) -> bool:
        """While lost: match the frame against the mapped keyframes; on a confirmed match the tracker starts again
        from the pose (refined against the map), and the frame becomes a keyframe and is mapped."""
        view = self.map.view()
        last = self.keyframes.order[-1] if len(self.keyframes) else None
        match = self.recovery.search(inp, view.mapper, last)
        if match is None:
            return False
        pose, tracking = match.pose, None
        if self.cfg.tracking.enabled:
            tracking, _ = self.refiner.fine(inp.index, inp.rgb, inp.depth, inp.static_or_all, pose, view.gmap,
                                            view.exposure, view.depth_bias)
            if tracking.refined:
                pose = tracking.pose_c2w
        self.losses.relocalised()
        log.warning("relocalised at frame %d (%s) against keyframe %d: %d inlier matches, %s%s; tracking and mapping "
                    "resume", inp.index, inp.frame.name, match.keyframe, match.inliers, match.check,
                    ", refined against the map" if tracking is not None and tracking.refined else "")
        masks = self.masks.keyframe_mask(inp, pose, self.keyframes)
        self.keyframes.observe(self.coarse.relocalise(inp.frame, pose, ~masks.fused).window)
        self.coarse.commit(inp.index, pose)
        self.trajectory.commit(inp.index, inp.timestamp, pose)
        self._add_keyframe(inp, pose, pose.clone(), masks, tracking)
        return True

    # ------------------------------------------------------------------ the end
    def finish(self, frames: Optional[Iterable[Frame]] = None) -> SLAMResult:
        """The tracker's final global BA and trajectory filler, then the result.

        ``frames``: the sequence's frames again (in order); with ``frontend.refill`` every non-keyframe is then
        re-placed against its keyframe's final pose and mask (:mod:`dgslam.frontend.trajectory_filler`).
        """
        if self.num_frames == 0:
            raise ValueError("DGSLAM.finish: no frames were tracked")
        t0 = time.perf_counter()
        # the tracker's global BA and trajectory filler do not read the map: they run while the worker maps the last
        # keyframes
        refill = None
        if frames is not None and self.cfg.frontend.refill:
            refill = (self.inputs.replay(f) for f in frames)
        threads = self.cfg.slam.refill_threads or (self.threads.tracking + self.threads.mapping)
        poses, n = self.coarse.finish(refill, self.inputs.static_of, threads)
        if refill is not None and poses is not None:
            log.info("trajectory filler: %d frames re-placed against their keyframes' final poses and masks", n)
        if poses is None:  # the online poses are final
            out = torch.stack(self.trajectory.poses).numpy()
        else:
            out = poses.to(torch.float64).cpu().numpy()
            if out.shape != (self.num_frames, 4, 4):
                raise RuntimeError(f"the tracker's finish() gave {out.shape}, expected ({self.num_frames}, 4, 4)")
        self.map.wait()
        self.close()
        self.finish_s += time.perf_counter() - t0
        kf_idx = self.trajectory.rows_of(self.keyframes.order)
        lg = self.losses
        return SLAMResult(
            timestamps=np.asarray(self.trajectory.timestamps), poses=out, keyframe_indices=kf_idx,
            keyframe_poses=out[kf_idx] if kf_idx else np.zeros((0, 4, 4)), mapper=self.map.mapper,
            keyframes=self.map.infos, dynamic_masks=self.keyframes.dynamic_masks(), timing=self.timing,
            frames_lost=list(lg.frames_lost), losses=[list(x) for x in lg.losses],
            loss_times=[list(x) for x in lg.loss_times], relocalisations=lg.relocalisations,
            frames_skipped=list(self.inputs.skipped), pose_check_failures=lg.pose_check_failures,
        )

    def close(self, wait: bool = True) -> None:
        """Stop the mapping worker (after its queued tasks when ``wait``, else after the running one only)."""
        self.map.close(wait=wait)

    # ------------------------------------------------------------------ read-only views (outputs, viewer, tests)
    num_frames = property(lambda self: self.trajectory.num_frames, doc="Frames on the trajectory so far.")
    num_keyframes = property(lambda self: len(self.keyframes), doc="Keyframes registered.")

    @property
    def map_size(self) -> int:
        """Gaussians after the last finished mapping task (readable while the worker runs)."""
        return self.map.size

    map_intr = property(lambda self: self.map.mapper.intr, doc="Intrinsics of the map's resolution.")
    lost = property(lambda self: self.losses.lost, doc="Tracking is lost (the last frames got no pose).")

    @property
    def timing(self) -> dict[str, float]:
        """Seconds per stage so far."""
        tracking = self.refiner.seconds + self.recovery.seconds + self.geometry.seconds
        return {"frontend": self.frontend_s + self.inputs.retime_s, "masks": self.masks.seconds, "tracking": tracking,
                "mapping": self.map.mapping_s, "finish": self.finish_s, "mapping_wait": self.map.wait_s}

    def current_trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        """(timestamps ``[n]``, poses ``[n, 4, 4]``) of the frames tracked so far, as known online."""
        return self.trajectory.current()

    def has_pose(self, index: int) -> bool:  # noqa: D102
        return self.trajectory.has(index)

    def keyframe_poses(self) -> dict[int, Tensor]:
        """Keyframe index -> ``[4, 4]`` camera-to-world pose as last handed to the map."""
        return self.keyframes.settled_poses()

    keyframe_order = lambda self: list(self.keyframes.order)  # noqa: E731  (the keyframe indices in order)

    def dynamic_mask(self, index: int) -> Optional[Tensor]:
        """Keyframe ``index``'s ``[H, W]`` bool motion mask (True = dynamic), None for a frame that is not one."""
        return self.keyframes.dynamic(index) if index in self.keyframes else None

    def map_view(self, wait: bool = True) -> MapView:
        """The map after every task submitted so far (waits for the worker); ``wait=False``: the map as it is, for a
        caller that has made it stable itself (the worker stopped after a failure, or idle)."""
        return self.map.view() if wait else self.map.current()

    def on_map(self, fn: Callable[[MapView], None], name: str) -> None:
        """Run ``fn(view)`` on the mapping worker after the tasks submitted so far (the viewer's copies)."""
        self.map.submit_all([ReadTask(fn, name)])

    def sync(self) -> None:
        """Wait until the mapping worker has run every task submitted so far."""
        self.map.wait()

    def loss_summary(self) -> dict:
        """``metrics.json``'s tracking-loss counts so far."""
        return self.losses.summary(len(self.inputs.skipped))

    # ------------------------------------------------------------------ checkpoints (dgslam/slam/checkpoint.py)
    def state_dict(self) -> dict:
        """The loop's side of a checkpoint: each part's own versioned state (the map side's is taken on the worker)."""
        return {"version": STATE_VERSION, "inputs": self.inputs.state_dict(), "trajectory": self.trajectory.state_dict(),
                "keyframes": self.keyframes.state_dict(), "masks": self.masks.state_dict(),
                "coarse": self.coarse.state_dict(), "recovery": self.recovery.state_dict(),
                "losses": self.losses.state_dict(), "keyframes_made": self.keyframes_made,
                "refiner": self.refiner.state_dict(), "geometry": self.geometry.state_dict(),
                "seconds": {"frontend": self.frontend_s, "finish": self.finish_s},
                "rng": (torch.get_rng_state(), np.random.get_state())}

    def load_state_dict(self, state: dict) -> None:
        if state.get("version") != STATE_VERSION:
            raise ck.CheckpointError(f"the checkpoint's loop state is version {state.get('version')}; this dgslam "
                                     f"reads version {STATE_VERSION}: start the run again without --resume")
        self.inputs.load_state_dict(state["inputs"])
        self.trajectory.load_state_dict(state["trajectory"])
        self.keyframes.load_state_dict(state["keyframes"])
        self.masks.load_state_dict(state["masks"])
        self.coarse.load_state_dict(state["coarse"])
        self.recovery.load_state_dict(state["recovery"])
        self.losses.load_state_dict(state["losses"])
        self.keyframes_made = int(state["keyframes_made"])
        self.refiner.load_state_dict(state["refiner"])
        self.geometry.load_state_dict(state["geometry"])
        self.frontend_s, self.finish_s = state["seconds"]["frontend"], state["seconds"]["finish"]
        rng_torch, rng_np = state["rng"]
        torch.set_rng_state(rng_torch)
        np.random.set_state(rng_np)

    def checkpoint(self, commit: Callable[[bytes, bytes, set], None], store) -> None:
        """Take a checkpoint of the state after the frames stepped so far.

        The loop's side is pickled now; the map's side by a task queued behind the tasks already submitted, so it is
        the map those frames made. ``commit(main_bytes, map_bytes, blob_names)`` then runs on the worker (in order
        with the other tasks). ``store``: the :class:`dgslam.slam.checkpoint.BlobStore` large tensors go to.
        """
        token = store.begin()
        try:
            main_bytes, names = ck.dumps(self.state_dict(), store, token)
        except BaseException:
            store.end(token)
            raise

        def write(side_state: dict) -> None:
            try:
                map_bytes, map_names = ck.dumps(side_state, store, token)
                commit(main_bytes, map_bytes, names | map_names)
            finally:
                store.end(token)

        self.map.submit_all([CheckpointTask(write, f"checkpoint after {self.num_frames} frames")])

    def restore(self, main_bytes: bytes, map_bytes: bytes, store) -> None:
        """Continue from a checkpoint (:meth:`checkpoint`'s two parts); the config, device, semantic provider and
        worker stay this object's own."""
        self.map.wait()
        self.load_state_dict(ck.loads(main_bytes, store, self.device))
        side = ck.loads(map_bytes, store, self.device)
        try:
            self.map.load_state_dict(side)
        except ValueError as e:
            raise ck.CheckpointError(f"{e}: start the run again without --resume") from None
