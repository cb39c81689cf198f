"""The DROID-style coarse tracker (paper 3.3): motion filter -> keyframe window -> masked dense BA.

Per frame (:meth:`Frontend.track`):

1. The frame is registered with the flow update operator; the motion filter measures its mean
   flow to the last keyframe.
2. Too little motion: the frame is placed by a pose-only BA against the last keyframe
   (``filler_rounds`` update rounds) and anchored to it (:mod:`dgslam.frontend.trajectory_filler`).
3. Enough motion: it becomes a keyframe (initial pose by ``motion_model``, inverse depth from the
   sensor where valid), gets neighbour and proximity edges (:mod:`dgslam.frontend.factor_graph`),
   and ``iters1`` rounds of (update operator -> dense BA over the window) run. After the first
   round, ``mask_callback`` may give its motion mask. If the second-newest keyframe is then
   redundant (flow distance to the one before below ``keyframe_thresh``) it is removed and
   anchored; otherwise ``iters2`` more rounds run.

Poses: camera-to-world outside (:mod:`dgslam.geometry.se3`), world-to-camera inside the BA. The
first frame's pose is the identity. All BA state is float64. Deterministic for a given input on
the CPU (no randomness; ties broken by stable sorts).
"""
from __future__ import annotations

import bisect
import copy
import threading
import time
from collections import defaultdict
from dataclasses import dataclass
from typing import Callable, Iterable, Optional

import numpy as np
import torch

from dgslam.data.frame import Frame
from dgslam.frontend.ba import BAParams, dense_ba
from dgslam.frontend.config import FrontendConfig
from dgslam.frontend.factor_graph import (
    EdgeData,
    FactorGraph,
    depth_to_cell_disparity,
    limit_new_pairs,
    mask_to_cells,
    masked_weight,
    select_proximity_edges,
)
from dgslam.frontend.motion_filter import MotionFilter
from dgslam.frontend.trajectory_filler import Anchor, anchor_of, resolve_pose
from dgslam.frontend.update import FlowRevision, UpdateOperator, make_update_operator
from dgslam.geometry import se3
from dgslam.geometry.camera import Intrinsics
from dgslam.geometry.projective import frame_distance, reproject
from dgslam.utils import packed

Tensor = torch.Tensor
F64 = torch.float64


@dataclass
class TrackResult:
    """What :meth:`Frontend.track` says about one frame."""

    frame_index: int  # the frame's index
    is_keyframe: bool  # it entered the keyframe window
    keyframe_id: int  # frame index of its keyframe (itself, or the keyframe it is anchored to)
    pose_c2w: Tensor  # [4, 4] float64 camera-to-world pose now
    num_edges: int  # active edges in the factor graph after this frame
    mean_flow: float  # working-res pixels, motion-filter flow to the last keyframe (0 for the first frame)


@dataclass
class _Keyframe:
    pose_cw: Tensor  # [4, 4] float64 world-to-camera
    disp: Tensor  # [h, w] float64 inverse depth (1/m)
    disp_sens: Tensor  # [h, w] float64 sensor inverse depth (0 = none)
    mask: Tensor  # [h, w] float64 static cell weights (1 static)
    eta: Optional[Tensor] = None  # [h, w] DROID damping from the last update


class Frontend:
    """Coarse tracker; see the module docstring. ``intrinsics`` are those of the frames passed to
    :meth:`track` (after the loader's resize); frames whose sides are not multiples of 8 are
    cropped at the right/bottom."""

    def __init__(
        self,
        cfg: FrontendConfig,
        intrinsics: Intrinsics,
        device: torch.device,
        update_op: Optional[UpdateOperator] = None,
    ):
        self.cfg = cfg
        self.device = torch.device(device)
        self.H, self.W = intrinsics.height // 8 * 8, intrinsics.width // 8 * 8
        if self.H == 0 or self.W == 0:
            raise ValueError(f"frontend: frames of {intrinsics.width}x{intrinsics.height} are smaller than 8 pixels")
        self.intr = Intrinsics(intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy, self.W, self.H)
        self.h, self.w = self.H // 8, self.W // 8
        # the grid's intrinsics: the working frame scaled by 1/8 (pixel-centre convention)
        self.gintr = self.intr.scaled(self.w, self.h)
        self.op = update_op if update_op is not None else make_update_operator(cfg, self.device)
        self.params = BAParams(
            lm=cfg.ba_lm,
            ep=cfg.ba_ep,
            disp_damping=cfg.ba_disp_damping,
            prior_weight=cfg.depth_prior_weight,
            min_depth=cfg.min_depth,
            min_disp=cfg.min_disp,
        )
        self.filter = MotionFilter(cfg.filter_thresh, cfg.filter_min_static)
        self.graph = FactorGraph(cfg.max_factors, cfg.max_age, self.device, cfg.max_inactive)
        self.kf: dict[int, _Keyframe] = {}
        self.kf_order: list[int] = []  # keyframes in the store, oldest first
        self.kf_in_op: set[int] = set()
        self.anchors: dict[int, Anchor] = {}
        self.frames: list[int] = []  # every tracked frame index, in order
        self.pose_now: dict[int, Tensor] = {}  # pose_cw of each frame when tracked
        self._global_ba_done = False
        self.pinned: set[int] = set()  # keyframes whose poses the BAs hold fixed (pin_keyframe)
        self._prev_cw: list[Tensor] = []  # the last two tracked poses (motion model)
        self.timings: dict[str, float] = defaultdict(float)  # seconds: flow, ba, other
        self.undoable = False  # keep what undo_last() needs (the SLAM loop's tracking-loss check sets it)
        self._undo: Optional[dict] = None

    # ------------------------------------------------------------------ public API
    def track(
        self,
        frame: Frame,
        static_mask: Optional[Tensor] = None,
        mask_callback: Optional[Callable[["Frontend", int], Optional[Tensor]]] = None,
    ) -> TrackResult:
        """Track one frame.

        Args:
            frame: the RGB-D frame (``rgb [H, W, 3]`` in [0, 1], ``depth [H, W]`` metres).
            static_mask: [H, W] float/bool, 1 = static (e.g. ground-truth masks); None = all static.
            mask_callback: ``cb(frontend, frame_index)``, called for a new keyframe after its first
                BA round; may return its [H, W] static mask, used by the remaining rounds.
        """
        t_start = time.perf_counter()
        flow0, ba0 = self.timings["flow"], self.timings["ba"]
        idx = int(frame.index)
        if self.frames and idx <= self.frames[-1]:
            raise ValueError(f"frontend: frame index {idx} after {self.frames[-1]}; indices must increase")
        image, depth = self._prepare(frame)
        mask_cells = self._mask_cells(static_mask, idx)
        disp_sens, disp_init = depth_to_cell_disparity(
            depth, self.cfg.depth_cell_min_valid, self.cfg.depth_cell_max_spread, self.cfg.min_depth
        )
        disp_sens, disp_init = disp_sens.to(F64), disp_init.to(F64)
        tf = time.perf_counter()
        self.op.add_frame(idx, image, depth)
        self.timings["flow"] += time.perf_counter() - tf

        self._undo = None
        if not self.kf_order:
            pose = torch.eye(4, dtype=F64, device=self.device)
            self._add_keyframe(idx, pose, disp_sens, disp_init, mask_cells, init_disp=None)
            result = self._finish(idx, pose, True, idx, 0.0)
        else:
            last = self.kf_order[-1]
            tf = time.perf_counter()
            undo = {"idx": idx, "frames": len(self.frames), "prev_cw": list(self._prev_cw),
                    "last_flow": self.filter.last_flow} if self.undoable else None
            admit = self.filter.admit(self.op, last, idx, self.kf[last].mask if self.cfg.filter_static else None)
            gap = self.cfg.max_keyframe_gap
            # frames tracked since the last keyframe, this one included (self.frames is sorted)
            admit = admit or (gap > 0 and len(self.frames) - bisect.bisect_left(self.frames, last) >= gap)
            self.timings["flow"] += time.perf_counter() - tf
            init = self._predict_pose()
            if admit:
                if undo is not None:  # a keyframe's BA moves the window: keep a copy of everything it changes
                    undo["state"] = self._snapshot()
                result = self._track_keyframe(idx, init, disp_sens, disp_init, mask_cells, mask_callback)
            else:
                result = self._track_non_keyframe(idx, last, init, mask_cells)
            self._undo = undo
        spent = time.perf_counter() - t_start
        self.timings["other"] += spent - (self.timings["flow"] - flow0) - (self.timings["ba"] - ba0)
        self.timings["frames"] += 1
        return result

    def __getstate__(self) -> dict:
        # a checkpoint (dgslam.slam.checkpoint) is taken between frames: the undo copy of the last frame is not needed;
        # the per-frame histories go as a few arrays (dgslam.utils.packed: a checkpoint's cost must not grow with the run)
        state = dict(self.__dict__)
        state["_undo"] = None
        state["pose_now"] = packed.pack_tensor_dict(self.pose_now)
        state["anchors"] = (np.asarray(list(self.anchors), dtype=np.int64),
                            np.asarray([a.keyframe for a in self.anchors.values()], dtype=np.int64),
                            packed.pack_tensors([a.rel_cw for a in self.anchors.values()]))
        state["frames"] = np.asarray(self.frames, dtype=np.int64)
        return state

    def __setstate__(self, state: dict) -> None:
        state = dict(state)
        state["pose_now"] = packed.unpack_tensor_dict(state["pose_now"])
        if isinstance(state["anchors"], tuple):  # packed (a plain dict: a checkpoint written before the packing)
            keys, kfs, rels = state["anchors"]
            state["anchors"] = {int(f): Anchor(int(k), r)
                                for f, k, r in zip(keys.tolist(), kfs.tolist(), packed.unpack_tensors(rels))}
        state["frames"] = [int(f) for f in np.asarray(state["frames"], dtype=np.int64).tolist()]
        self.__dict__.update(state)
        if "min_static" not in self.filter.__dict__:  # a checkpoint from before frontend.filter_min_static
            self.filter.min_static = float(self.cfg.filter_min_static)

    def _snapshot(self) -> dict:
        """A deep copy of the mutable state (a DROID network is shared, not copied)."""
        skip = ("cfg", "device", "intr", "gintr", "params", "timings", "_undo", "undoable")
        state = {k: v for k, v in self.__dict__.items() if k not in skip}
        # the per-frame histories only grow, and their tensors are replaced, never changed in place: shallow copies
        # undo them exactly (a deep copy of every frame's pose at every keyframe made a long run slow down)
        memo = {id(self.pose_now): dict(self.pose_now), id(self.anchors): dict(self.anchors),
                id(self.frames): list(self.frames)}
        net = getattr(self.op, "net", None)
        if net is not None:
            memo[id(net)] = net
        return copy.deepcopy(state, memo)

    def undo_last(self) -> None:
        """Forget the frame of the last :meth:`track` as if it had never been seen (the SLAM loop judged its pose
        lost; needs ``undoable`` set before that track; not for the first frame)."""
        u = self._undo
        if u is None:
            raise RuntimeError("frontend: nothing to undo (undoable not set, the first frame, or undone already)")
        self._undo = None
        idx = u["idx"]
        if "state" in u:  # a keyframe: the state from before its BA (its features were already in the operator)
            self.__dict__.update(u["state"])
            self.op.remove_frame(idx)
        else:
            del self.frames[u["frames"]:]
            self.pose_now.pop(idx, None)
            self.anchors.pop(idx, None)
            self._prev_cw = u["prev_cw"]
        self.filter.last_flow = u["last_flow"]

    def relocalise(self, frame: Frame, pose_c2w: Tensor, static_mask: Optional[Tensor] = None) -> TrackResult:
        """Start again at ``frame`` from a pose found by relocalisation (``[4, 4]`` camera-to-world) after tracking
        was lost: the frame becomes a keyframe, pinned (it fixes where what follows lies), and the motion model starts
        from rest. Later keyframes get edges to it and, by the usual proximity rule, to the keyframes before the loss."""
        idx = int(frame.index)
        if self.frames and idx <= self.frames[-1]:
            raise ValueError(f"frontend: frame index {idx} after {self.frames[-1]}; indices must increase")
        image, depth = self._prepare(frame)
        mask_cells = self._mask_cells(static_mask, idx)
        disp_sens, disp_init = depth_to_cell_disparity(
            depth, self.cfg.depth_cell_min_valid, self.cfg.depth_cell_max_spread, self.cfg.min_depth
        )
        self.op.add_frame(idx, image, depth)
        pose_cw = se3.inverse(pose_c2w.to(F64)).to(self.device)
        self._add_keyframe(idx, pose_cw, disp_sens.to(F64), disp_init.to(F64), mask_cells, init_disp=None)
        self.pinned.add(idx)
        self._prev_cw = []
        self.filter.last_flow = 0.0
        self._undo = None
        self._release_old_frames()
        return self._finish(idx, pose_cw, True, idx, 0.0)

    def keyframe_ids(self) -> list[int]:
        """Frame indices of the keyframes of the current window (oldest first)."""
        return list(self.kf_order[-self.cfg.frontend_window :])

    def all_keyframe_ids(self) -> list[int]:
        """Frame indices of every keyframe kept so far (oldest first)."""
        return list(self.kf_order)

    def keyframe_pose(self, frame_idx: int) -> Tensor:
        """[4, 4] float64 camera-to-world pose of keyframe ``frame_idx``."""
        return se3.inverse(self._kf(frame_idx).pose_cw)

    def set_keyframe_pose(self, frame_idx: int, pose_c2w: Tensor) -> None:
        """Overwrite a keyframe's pose (hybrid tracking writes its refined pose back)."""
        self._kf(frame_idx).pose_cw = se3.inverse(pose_c2w.to(F64).to(self.device))

    def pin_keyframe(self, frame_idx: int, pinned: bool = True) -> None:
        """Hold keyframe ``frame_idx``'s pose fixed in every later BA (the SLAM loop trusts a pose from elsewhere,
        e.g. fine tracking against the map); ``pinned=False`` releases it."""
        self._kf(frame_idx)
        (self.pinned.add if pinned else self.pinned.discard)(frame_idx)

    def pose_cost(self, frame_idx: int, pose_c2w: Optional[Tensor] = None) -> float:
        """The flow evidence on keyframe ``frame_idx``'s pose: the weighted squared residual ``sum w |target - coords|^2``
        (1/8-grid pixels^2) of the last update round's edges that touch it, with its pose replaced by ``pose_c2w``
        (None = its current pose) and every other pose and depth as they are. NaN when it has no such edge."""
        self._kf(frame_idx)  # a keyframe, or KeyError
        e = self.graph.last
        if e is None or e.ii.numel() == 0:
            return float("nan")
        sel = ((e.ii == frame_idx) | (e.jj == frame_idx)).nonzero().reshape(-1)
        sel = torch.tensor([int(s) for s in sel if int(e.ii[s]) in self.kf and int(e.jj[s]) in self.kf],
                           dtype=torch.long, device=self.device)
        if sel.numel() == 0:
            return float("nan")
        ii, jj = e.ii[sel], e.jj[sel]
        frames = sorted(set(ii.tolist()) | set(jj.tolist()), key=self.kf_order.index)
        poses, disps, _, masks, pos = self._stack(frames)
        if pose_c2w is not None:
            poses = poses.clone()
            poses[pos[frame_idx]] = se3.inverse(pose_c2w.to(F64).to(self.device))
        li = torch.tensor([pos[f] for f in ii.tolist()], device=self.device)
        lj = torch.tensor([pos[f] for f in jj.tolist()], device=self.device)
        rep = reproject(poses, disps, self.gintr, li, lj, min_depth=self.cfg.min_depth)
        target = e.target[sel].to(F64)
        w = self._weight(e.weight[sel], masks, li, lj, rep.coords, target) * rep.valid[..., None]
        return float((w * (target - rep.coords) ** 2).sum())

    def set_static_mask(self, frame_idx: int, mask: Tensor) -> None:
        """Set keyframe ``frame_idx``'s [H, W] static mask (1 static); later BAs use it."""
        self._kf(frame_idx).mask = self._mask_cells(mask, frame_idx)

    def keyframe_depth(self, frame_idx: int) -> Tensor:
        """[h, w] float64 DEPTH in metres (1 / the BA's inverse depth) of keyframe ``frame_idx`` on the 1/8 grid."""
        return 1.0 / self._kf(frame_idx).disp

    def keyframe_inverse_depth(self, frame_idx: int) -> Tensor:
        """[h, w] float64 inverse depth (1/m) of keyframe ``frame_idx`` on the 1/8 grid."""
        return self._kf(frame_idx).disp.clone()

    def edges(self) -> EdgeData:
        """Edges of the last update round (frame indices, targets, weights, induced coords)."""
        if self.graph.last is None:
            z = torch.zeros(0, dtype=torch.long, device=self.device)
            e = torch.zeros(0, self.h, self.w, 2, device=self.device)
            return EdgeData(z, z, e, e, e)
        return self.graph.last

    def global_ba(self) -> None:
        """The final global BA over all keyframes (``frontend.global_ba``), once; :meth:`finalize` runs it if not yet."""
        if self._global_ba_done:
            return
        self._global_ba_done = True
        if self.cfg.global_ba and len(self.kf_order) > 2:
            self._global_ba()

    def finalize(self) -> Tensor:
        """[num_frames, 4, 4] float64 camera-to-world poses of every tracked frame, in tracking order
        (optional global BA over all keyframes first, then the anchored frames follow their keyframes)."""
        self.global_ba()
        kposes = {k: v.pose_cw for k, v in self.kf.items()}
        out = [se3.inverse(resolve_pose(f, kposes, self.anchors)) for f in self.frames]
        if not out:
            return torch.zeros(0, 4, 4, dtype=F64)
        return torch.stack(out)

    def frame_indices(self) -> list[int]:
        """Frame indices of every tracked frame, in the order of :meth:`finalize`'s rows."""
        return list(self.frames)

    # ------------------------------------------------------------------ per-frame work
    def _prepare(self, frame: Frame) -> tuple[Tensor, Tensor]:
        rgb, depth = np.asarray(frame.rgb), np.asarray(frame.depth)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or depth.shape != rgb.shape[:2]:
            raise ValueError(f"frontend: frame {frame.index}: rgb {rgb.shape} / depth {depth.shape} not [H, W, 3] / [H, W]")
        if rgb.shape[0] < self.H or rgb.shape[1] < self.W:
            raise ValueError(f"frontend: frame {frame.index} is {rgb.shape[1]}x{rgb.shape[0]}, expected {self.W}x{self.H}")
        image = torch.from_numpy(np.ascontiguousarray(rgb[: self.H, : self.W])).to(self.device, torch.float32)
        image = image.permute(2, 0, 1).contiguous()
        d = torch.from_numpy(np.ascontiguousarray(depth[: self.H, : self.W])).to(self.device, torch.float32)
        return image, d

    def _mask_cells(self, mask: Optional[Tensor], idx: int) -> Tensor:
        if mask is None:
            return torch.ones(self.h, self.w, dtype=F64, device=self.device)
        m = torch.as_tensor(mask, device=self.device)
        if m.shape[0] < self.H or m.shape[1] < self.W or m.ndim != 2:
            raise ValueError(f"frontend: static mask of frame {idx} has shape {tuple(m.shape)}, expected [{self.H}, {self.W}]")
        return mask_to_cells(m[: self.H, : self.W], self.cfg.mask_min_static, self.cfg.mask_erode_cells).to(F64)

    def _predict_pose(self) -> Tensor:
        last = self._prev_cw[-1]
        if self.cfg.motion_model == "constant_velocity" and len(self._prev_cw) >= 2:
            return se3.extrapolate_constant_velocity(self._prev_cw[-2], last)
        return last.clone()

    def _finish(self, idx: int, pose_cw: Tensor, is_kf: bool, kf_id: int, flow: float) -> TrackResult:
        pose_cw = se3.orthonormalize(pose_cw)
        self.frames.append(idx)
        self.pose_now[idx] = pose_cw
        self._prev_cw = (self._prev_cw + [pose_cw])[-2:]
        return TrackResult(idx, is_kf, kf_id, se3.inverse(pose_cw), len(self.graph), flow)

    def _add_keyframe(
        self, idx: int, pose_cw: Tensor, disp_sens: Tensor, disp_init: Tensor, mask: Tensor, init_disp: Optional[float]
    ) -> None:
        """Store a keyframe; cells without sensor depth start at ``init_disp`` (default: the frame's mean)."""
        if init_disp is None:
            valid = disp_init > 0
            init_disp = float(disp_init[valid].mean()) if bool(valid.any()) else 1.0
        disp = torch.where(disp_init > 0, disp_init, torch.full_like(disp_init, init_disp))
        self.kf[idx] = _Keyframe(pose_cw=pose_cw, disp=disp, disp_sens=disp_sens, mask=mask)
        self.kf_order.append(idx)
        self.kf_in_op.add(idx)

    def _track_non_keyframe(self, idx: int, last: int, init_cw: Tensor, mask: Tensor) -> TrackResult:
        """Pose-only BA of the frame against the last keyframe's cells, then anchor it there."""
        pose = self._place(idx, last, init_cw, mask)
        self.op.remove_frame(idx)
        self.anchors[idx] = anchor_of(pose, self.kf[last].pose_cw, last)
        return self._finish(idx, pose, False, last, self.filter.last_flow)

    def refill(self, frames: Iterable[Frame], static_mask: Optional[Callable[[Frame], Optional[Tensor]]] = None,
               threads: int = 1) -> int:
        """Second pass over the sequence (DROID-SLAM's trajectory filler): re-place every frame that is not a keyframe.

        Online, a frame was placed against the keyframe before it with that keyframe's mask and pose of the moment;
        the first keyframes in particular had no motion mask yet (nothing to warp against). Here each such frame is
        placed again by the same pose-only BA against the surviving keyframe before it, now with that keyframe's final
        pose, depths and (re-judged) mask, starting from its current pose, and re-anchored there. Order: the last
        :meth:`track`, then :meth:`global_ba`, then this, then :meth:`finalize` (which does not repeat the global BA).
        ``frames`` must hold the tracked frames in order (others are skipped); ``static_mask(frame)`` gives a frame's
        own [H, W] static mask (None = all static). Returns the number of frames re-placed.

        ``threads > 1`` (the classical operator only): the runs of frames between two keyframes are placed by that
        many threads, each with its own operator. A frame's placement depends only on its anchor keyframe (final by
        now) and its own data, so the result is the same as with one thread.
        """
        from dgslam.frontend.classical import ClassicalUpdate

        if threads > 1 and type(self.op) is ClassicalUpdate:
            return self._refill_threads(frames, static_mask, threads)
        kf_set = set(self.kf_order)
        tracked = set(self.frames)
        added: list[int] = []  # keyframes this pass put back into the operator
        anchor, n = None, 0
        kposes = {k: v.pose_cw for k, v in self.kf.items()}
        for frame in frames:
            idx = int(frame.index)
            if idx not in tracked:
                continue
            if idx in kf_set:
                if idx not in self.kf_in_op:
                    image, depth = self._prepare(frame)
                    self.op.add_frame(idx, image, depth)
                    added.append(idx)
                for k in [a for a in added if a != idx]:  # only the current anchor is needed
                    self.op.remove_frame(k)
                    added.remove(k)
                anchor = idx
                continue
            if anchor is None:
                continue
            init = resolve_pose(idx, kposes, self.anchors)
            image, depth = self._prepare(frame)
            self.op.add_frame(idx, image, depth)
            mask = self._mask_cells(None if static_mask is None else static_mask(frame), idx)
            pose = self._place(idx, anchor, init, mask)
            self.op.remove_frame(idx)
            self.anchors[idx] = anchor_of(pose, self.kf[anchor].pose_cw, anchor)
            n += 1
        for k in added:
            self.op.remove_frame(k)
        return n

    def _refill_threads(self, frames: Iterable[Frame], static_mask, threads: int) -> int:
        """:meth:`refill` by ``threads`` threads (see there): the loop reads the frames and hands out one job per run
        of frames after a keyframe (at most 2 x threads jobs wait at a time, so memory stays bounded).

        A frame's start pose follows its anchor chain, which can pass through an earlier frame that this pass
        re-places (a keyframe removed as redundant): the job then waits for the job of that frame, as the one-thread
        order would have placed it first (jobs run in submission order, so a job only waits for running ones)."""
        import queue
        from concurrent.futures import ThreadPoolExecutor

        from dgslam.frontend.classical import ClassicalUpdate
        from dgslam.utils.threads import set_torch_threads

        kf_set = set(self.kf_order)
        tracked = set(self.frames)
        kposes = {k: v.pose_cw for k, v in self.kf.items()}
        ops: queue.Queue = queue.Queue()
        for _ in range(threads):
            ops.put(ClassicalUpdate(self.cfg, self.device))

        job_of: dict = {}  # frame -> the future of the job that re-places it
        own = threading.local()  # own.frames: the frames of the job this thread runs

        def start_pose(idx: int) -> Tensor:
            while True:
                f, waited = idx, False
                while f not in kposes:
                    nxt = self.anchors[f].keyframe
                    fut = job_of.get(nxt)
                    if fut is not None and not fut.done() and nxt not in own.frames:
                        fut.result()
                        waited = True
                        break
                    f = nxt
                if not waited:
                    return resolve_pose(idx, kposes, self.anchors)

        def job(anchor: int, a_img: Tensor, a_depth: Tensor, items: list) -> int:
            set_torch_threads(1)
            own.frames = {it[0] for it in items}
            op = ops.get()
            try:
                if anchor in self.kf_in_op:  # the entry the online front end made (as the one-thread filler uses)
                    op.adopt_frame(anchor, self.op)
                else:
                    op.add_frame(anchor, a_img, a_depth)
                for idx, image, depth, mask in items:
                    init = start_pose(idx)
                    op.add_frame(idx, image, depth)
                    pose = self._place(idx, anchor, init, mask, op=op)
                    op.remove_frame(idx)
                    self.anchors[idx] = anchor_of(pose, self.kf[anchor].pose_cw, anchor)
                op.remove_frame(anchor)
            finally:
                ops.put(op)
            return len(items)

        n, pending, cur = 0, [], None
        with ThreadPoolExecutor(max_workers=threads, thread_name_prefix="dgslam-refill") as ex:

            def submit(c):
                nonlocal n
                if c is None or not c[3]:
                    return
                while len(pending) >= 2 * threads:
                    n += pending.pop(0).result()
                fut = ex.submit(job, *c)
                for it in c[3]:
                    job_of[it[0]] = fut
                pending.append(fut)

            for frame in frames:
                idx = int(frame.index)
                if idx not in tracked:
                    continue
                if idx in kf_set:
                    submit(cur)
                    image, depth = self._prepare(frame)
                    cur = (idx, image, depth, [])
                    continue
                if cur is None:
                    continue
                image, depth = self._prepare(frame)
                mask = self._mask_cells(None if static_mask is None else static_mask(frame), idx)
                cur[3].append((idx, image, depth, mask))
            submit(cur)
            for f in pending:
                n += f.result()
        return n

    def _place(self, idx: int, last: int, init_cw: Tensor, mask: Tensor, op: Optional[UpdateOperator] = None) -> Tensor:
        """Pose-only BA (``filler_rounds`` update rounds) of frame ``idx`` (in the operator ``op``, default the front
        end's) against keyframe ``last``."""
        op = self.op if op is None else op
        kf = self.kf[last]
        poses = torch.stack([kf.pose_cw, init_cw])
        disps = torch.stack([kf.disp, kf.disp])  # the frame's disp is unused (it is no source)
        masks = torch.stack([kf.mask, mask])
        li, lj = torch.tensor([0], device=self.device), torch.tensor([1], device=self.device)
        fi, fj = torch.tensor([last], device=self.device), torch.tensor([idx], device=self.device)
        fixed = torch.tensor([True, False], device=self.device)
        for _ in range(self.cfg.filler_rounds):
            rep = reproject(poses, disps, self.gintr, li, lj, min_depth=self.cfg.min_depth)
            rev = self._update(fi, fj, rep.coords, rep.valid, op=op)
            wgt = self._weight(rev.weight, masks, li, lj, rep.coords, rev.target)
            tb = time.perf_counter()
            poses, _ = dense_ba(poses, disps, self.gintr, li, lj, rev.target.to(F64), wgt, fixed, self.params,
                                iters=self.cfg.filler_ba_iters, motion_only=True)
            self.timings["ba"] += time.perf_counter() - tb
        op.drop_edges(fi, fj)
        return poses[1]

    def _track_keyframe(self, idx, init_cw, disp_sens, disp_init, mask, mask_callback) -> TrackResult:
        prev = self.kf[self.kf_order[-1]]
        self._add_keyframe(idx, init_cw, disp_sens, disp_init, mask, init_disp=float(prev.disp.mean()))
        self._propose_edges()
        kf_id = idx
        for r in range(self.cfg.iters1):
            self._window_round()
            if r == 0 and mask_callback is not None:
                m = mask_callback(self, idx)
                if m is not None:
                    self.set_static_mask(idx, m)
        removed = False
        if len(self.kf_order) >= 3:
            a, b = self.kf_order[-3], self.kf_order[-2]
            if self._distance([a, b], [b, a]).mean() < self.cfg.keyframe_thresh:
                self._remove_keyframe(b, a)
                removed = True
        if not removed:
            for _ in range(self.cfg.iters2):
                self._window_round()
        self._release_old_frames()
        return self._finish(idx, self.kf[idx].pose_cw, True, kf_id, self.filter.last_flow)

    # ------------------------------------------------------------------ graph and BA
    def _stack(self, frames: list[int]) -> tuple[Tensor, Tensor, Tensor, Tensor, dict[int, int]]:
        pos = {f: k for k, f in enumerate(frames)}
        ks = [self.kf[f] for f in frames]
        return (
            torch.stack([k.pose_cw for k in ks]),
            torch.stack([k.disp for k in ks]),
            torch.stack([k.disp_sens for k in ks]),
            torch.stack([k.mask for k in ks]),
            pos,
        )

    def _distance(self, src: list[int], dst: list[int]) -> Tensor:
        frames = sorted(set(src) | set(dst), key=self.kf_order.index)
        poses, disps, _, _, pos = self._stack(frames)
        ii = torch.tensor([pos[f] for f in src], device=self.device)
        jj = torch.tensor([pos[f] for f in dst], device=self.device)
        return frame_distance(poses, disps, self.gintr, ii, jj, self.cfg.beta, self.cfg.min_depth)

    def _propose_edges(self) -> None:
        cfg = self.cfg
        t = len(self.kf_order)
        t0 = max(t - cfg.proximity_sources, 0)
        t1 = max(t - cfg.frontend_window, 0)
        src = self.kf_order[t0:]
        dst = self.kf_order[t1:]
        si = [f for f in src for _ in dst]
        dj = [g for _ in src for g in dst]
        dist = self._distance(si, dj).reshape(len(src), len(dst))
        posmap = {f: k for k, f in enumerate(self.kf_order)}
        existing = [(posmap[i], posmap[j]) for i, j in zip(self.graph.ii.tolist(), self.graph.jj.tolist())]
        es = select_proximity_edges(t, t0, t1, dist, existing, cfg.frontend_radius, cfg.frontend_nms,
                                    cfg.frontend_thresh, cfg.max_factors)
        if cfg.max_new_pairs >= 0:
            order = self.kf_order
            live = self.graph.pairs()
            es = limit_new_pairs(
                es, lambda i, j: (order[i], order[j]) in live or self.op.has_pair(order[i], order[j]),
                cfg.max_new_pairs, lambda i, j: max(i, j) == t - 1 and min(i, j) >= t - 2 - cfg.frontend_radius)
        self.graph.retire_old(self.op.retire_edges)
        self.graph.add([(self.kf_order[i], self.kf_order[j]) for i, j in es], self.op.retire_edges, remove_old=True)

    def _update(self, ii: Tensor, jj: Tensor, coords: Tensor, valid: Tensor,
                op: Optional[UpdateOperator] = None) -> FlowRevision:
        tf = time.perf_counter()
        rev = (self.op if op is None else op).update(ii, jj, coords.float(), valid)
        self.timings["flow"] += time.perf_counter() - tf
        return rev

    def _weight(self, weight: Tensor, masks: Tensor, li: Tensor, lj: Tensor, coords: Tensor,
                target: Optional[Tensor] = None) -> Tensor:
        """Operator weight x motion mask (source cells, and target frame where the cell lands if
        ``mask_target_frame``) x Huber weight of the residual ``target - coords`` (``ba_huber``)."""
        if self.cfg.mask_target_frame:
            w = masked_weight(weight.to(F64), masks, li, lj, coords)
        else:
            w = masked_weight(weight.to(F64), masks, li)
        if target is not None and self.cfg.ba_huber > 0:
            r = (target.to(F64) - coords.to(F64)).norm(dim=-1, keepdim=True)
            w = w * (self.cfg.ba_huber / r.clamp_min(self.cfg.ba_huber))
        return w

    def _window_round(self, edges: Optional[tuple[Tensor, Tensor]] = None, window: Optional[list[int]] = None,
                      fixed_first: Optional[int] = None) -> None:
        """One round: induced coords -> update operator -> dense BA over the frames of the edges."""
        cfg = self.cfg
        g = self.graph
        ii, jj = edges if edges is not None else (g.ii, g.jj)
        if ii.numel() == 0:
            return
        win = set(window if window is not None else self.kf_order[-cfg.frontend_window :])
        frames = set(ii.tolist()) | set(jj.tolist())
        recent = set(self.kf_order[-(cfg.frontend_window + cfg.inactive_margin):])
        if edges is None:
            g.prune_inactive(recent)
        inac = g.inactive_within(recent) if (cfg.use_inactive and edges is None) else None
        if inac is not None and inac.numel():
            frames |= set(g.ii_inac[inac].tolist()) | set(g.jj_inac[inac].tolist())
        frames = sorted(frames, key=self.kf_order.index)
        poses, disps, prior, masks, pos = self._stack(frames)
        li = torch.tensor([pos[f] for f in ii.tolist()], device=self.device)
        lj = torch.tensor([pos[f] for f in jj.tolist()], device=self.device)
        rep = reproject(poses, disps, self.gintr, li, lj, min_depth=cfg.min_depth)
        rev = self._update(ii, jj, rep.coords, rep.valid)
        if edges is None:
            g.last = EdgeData(ii.clone(), jj.clone(), rev.target, rev.weight, rep.coords.float())
            g.age = g.age + 1
        target = rev.target.to(F64)
        weight = self._weight(rev.weight, masks, li, lj, rep.coords, rev.target)
        bi, bj = li, lj
        if inac is not None and inac.numel():
            ia = torch.tensor([pos[f] for f in g.ii_inac[inac].tolist()], device=self.device)
            ja = torch.tensor([pos[f] for f in g.jj_inac[inac].tolist()], device=self.device)
            rep_a = reproject(poses, disps, self.gintr, ia, ja, min_depth=cfg.min_depth)
            wa = self._weight(g.weight_inac[inac], masks, ia, ja, rep_a.coords, g.target_inac[inac])
            bi, bj = torch.cat([li, ia]), torch.cat([lj, ja])
            target = torch.cat([target, g.target_inac[inac].to(F64)])
            weight = torch.cat([weight, wa])
        eta = None
        if rev.damping is not None and rev.damping_frames is not None:
            eta = torch.zeros_like(disps)
            for row, f in enumerate(rev.damping_frames.tolist()):
                if f in pos:
                    eta[pos[f]] = rev.damping[row].to(F64)
                    self.kf[f].eta = rev.damping[row].to(F64)
        nfix = cfg.ba_fixed_poses if fixed_first is None else fixed_first
        fixed = torch.zeros(len(frames), dtype=torch.bool, device=self.device)
        fixed[: max(nfix, 0)] = True
        for f in self.pinned:
            if f in pos:
                fixed[pos[f]] = True
        if bool(fixed.all()):
            return
        tb = time.perf_counter()
        poses, disps = dense_ba(poses, disps, self.gintr, bi, bj, target, weight, fixed, self.params,
                                iters=cfg.ba_iters, disp_prior=prior, eta=eta)
        self.timings["ba"] += time.perf_counter() - tb
        for f, k in pos.items():
            self.kf[f].pose_cw = poses[k]
            self.kf[f].disp = disps[k]

    def _remove_keyframe(self, frame: int, anchor: int) -> None:
        """Drop redundant keyframe ``frame``; it follows keyframe ``anchor`` from now on."""
        kf = self.kf.pop(frame)
        self.kf_order.remove(frame)
        self.pinned.discard(frame)
        self.anchors[frame] = anchor_of(kf.pose_cw, self.kf[anchor].pose_cw, anchor)
        self.graph.remove_frame(frame, self.op.drop_edges)
        self.op.remove_frame(frame)
        self.kf_in_op.discard(frame)

    def _release_old_frames(self) -> None:
        """Free the operator's data of keyframes that can no longer get edges (unless a global BA needs them)."""
        if self.cfg.global_ba:
            return
        keep = set(self.kf_order[-self.cfg.frontend_window :]) | set(self.graph.ii.tolist()) | set(self.graph.jj.tolist())
        for f in sorted(self.kf_in_op - keep):
            self.op.remove_frame(f)
            self.kf_in_op.discard(f)

    def _global_ba(self) -> None:
        """BA over all keyframes: neighbour + proximity edges (backend settings), first keyframe fixed."""
        cfg = self.cfg
        t = len(self.kf_order)
        src = [f for f in self.kf_order for _ in self.kf_order]
        dst = [g for _ in self.kf_order for g in self.kf_order]
        dist = self._distance(src, dst).reshape(t, t)
        es = select_proximity_edges(t, 0, 0, dist, [], cfg.global_ba_radius, cfg.global_ba_nms, cfg.global_ba_thresh,
                                    cfg.global_ba_factors_per_keyframe * t)
        pairs = sorted(set((self.kf_order[i], self.kf_order[j]) for i, j in es if i != j))
        ii = torch.tensor([p[0] for p in pairs], device=self.device)
        jj = torch.tensor([p[1] for p in pairs], device=self.device)
        for _ in range(cfg.global_ba_rounds):
            self._window_round(edges=(ii, jj), window=self.kf_order, fixed_first=1)
        self.op.drop_edges(ii, jj)

    def _kf(self, frame_idx: int) -> _Keyframe:
        if frame_idx not in self.kf:
            raise KeyError(f"frontend: frame {frame_idx} is not a keyframe (keyframes: {self.kf_order})")
        return self.kf[frame_idx]
