"""The DROID-style coarse tracker (paper 3.3): motion filter -> keyframe window -> masked dense BA.

Per frame (:meth:`Frontend.track`): the frame is registered with the flow update operator and the motion filter
measures its mean flow to the last keyframe. Too little motion: a pose-only BA against the last keyframe places it
and anchors it there (:mod:`dgslam.frontend.trajectory_filler`). Enough motion: it becomes a keyframe (initial pose
by ``motion_model``, inverse depth from the sensor where valid), gets neighbour and proximity edges
(:mod:`dgslam.frontend.factor_graph`), and one round (update operator -> masked dense BA over the window,
:mod:`dgslam.frontend.window_ba`) runs; ``track`` returns with ``needs_mask`` so the caller can judge the keyframe's
motion mask at that pose. :meth:`Frontend.complete_keyframe` takes the mask, runs the other ``iters1 - 1`` rounds,
removes the second-newest keyframe if it is redundant (flow distance to the one before below ``keyframe_thresh``;
it is anchored), and otherwise runs ``iters2`` more rounds.

Poses: camera-to-world outside (:mod:`dgslam.geometry.se3`), world-to-camera inside the BA. The
first frame's pose is the identity. All BA state is float64. Deterministic for a given input on
the CPU (no randomness; ties broken by stable sorts).
"""
from __future__ import annotations

import bisect
import copy
import time
from collections import defaultdict
from typing import Callable, Iterable, Optional

import numpy as np
import torch

from dgslam.data.frame import Frame
from dgslam.frontend.cells import CellGrid
from dgslam.frontend.config import FrontendConfig
from dgslam.frontend.factor_graph import EdgeData, FactorGraph
from dgslam.frontend.interface import CoarseResult, KeyframeUpdate
from dgslam.frontend.keyframe_window import FrontendKeyframe, KeyframeWindow
from dgslam.frontend.motion_filter import MotionFilter
from dgslam.frontend.operators import UpdateOperator, make_update_operator
from dgslam.frontend.trajectory_filler import Anchor, TrajectoryFiller, anchor_of, resolve_pose
from dgslam.frontend.trajectory_filler import pack_anchors, unpack_anchors
from dgslam.frontend.window_ba import WindowBA
from dgslam.geometry import se3
from dgslam.geometry.camera import Intrinsics

Tensor = torch.Tensor
F64 = torch.float64
STATE_VERSION = 1  # of Frontend.state_dict(); a state of another version is refused


class Frontend:
    """Coarse tracker; see the module docstring. ``intrinsics`` are those of the frames passed to
    :meth:`track` (after the loader's resize); frames whose sides are not multiples of 8 are
    cropped at the right/bottom."""

    fine_every_frame = False  # only keyframes are refined against the map (the trajectory filler places the rest)
    checks_coarse_pose = True  # a frame whose coarse pose fails the loop's check is undone here

    def __init__(self, cfg: FrontendConfig, intrinsics: Intrinsics, device: torch.device,
                 update_op: Optional[UpdateOperator] = None):
        self.cfg = cfg
        self.device = torch.device(device)
        self.H, self.W = intrinsics.height // 8 * 8, intrinsics.width // 8 * 8
        if self.H == 0 or self.W == 0:
            raise ValueError(f"frontend: frames of {intrinsics.width}x{intrinsics.height} are smaller than 8 pixels")
        self.intr = Intrinsics(intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy, self.W, self.H)
        self.grid = CellGrid(self.H, self.W, cfg, self.device)
        self.gintr = self.intr.scaled(self.grid.w, self.grid.h)  # the working frame scaled by 1/8 (pixel centres)
        self.op = update_op if update_op is not None else make_update_operator(cfg, self.device)
        self.filter = MotionFilter(cfg.filter_thresh, cfg.filter_min_static)
        self.graph = FactorGraph(cfg.max_factors, cfg.max_age, self.device, cfg.max_inactive)
        self.window = KeyframeWindow(cfg.frontend_window, self.device)
        self.timings: dict[str, float] = defaultdict(float)  # seconds: flow, ba, other; frames
        self.ba = WindowBA(cfg, self.gintr, self.device, self.window, self.graph, self.timings)
        self.anchors: dict[int, Anchor] = {}  # every tracked frame that is not a keyframe -> its anchor
        self.frames: list[int] = []  # every tracked frame index, in order
        self._prev_cw: list[Tensor] = []  # the last two tracked poses (motion model)
        self._global_ba_done = False
        self._undo: Optional[dict] = None  # what undo_last() needs (track(undoable=True))
        self._pending: Optional[int] = None  # the keyframe track() left for complete_keyframe()

    # ------------------------------------------------------------------ the CoarseTracker interface
    def track(self, frame: Frame, static: Optional[Tensor] = None, *, undoable: bool = False) -> CoarseResult:
        """Track one frame: ``rgb [H, W, 3]`` in [0, 1], ``depth [H, W]`` metres; ``static [H, W]`` float/bool, 1 =
        static (None = all static). ``undoable``: keep what :meth:`undo_last` needs. A new keyframe returns after its
        first BA round with ``needs_mask`` (when ``iters1 >= 1``): :meth:`complete_keyframe` must come next."""
        self._idle("track")
        t_start = time.perf_counter()
        flow0, ba0 = self.timings["flow"], self.timings["ba"]
        idx = int(frame.index)
        image, depth, mask_cells, disp_sens, disp_init = self._inputs(frame, static)
        tf = time.perf_counter()
        self.op.add_frame(idx, image, depth)
        self.timings["flow"] += time.perf_counter() - tf
        self._undo = None
        if not self.window.order:
            pose = torch.eye(4, dtype=F64, device=self.device)
            self._add_keyframe(idx, pose, disp_sens, disp_init, mask_cells, init_disp=None)
            result = self._finish(idx, pose, True, 0.0)
        else:
            last = self.window.order[-1]
            tf = time.perf_counter()
            undo = {"idx": idx, "frames": len(self.frames), "prev_cw": list(self._prev_cw),
                    "last_flow": self.filter.last_flow} if undoable else None
            admit = self.filter.admit(self.op, last, idx, self.window.kf[last].mask if self.cfg.filter_static else None)
            gap = self.cfg.max_keyframe_gap
            # frames tracked since the last keyframe, this one included (self.frames is sorted)
            admit = admit or (gap > 0 and len(self.frames) - bisect.bisect_left(self.frames, last) >= gap)
            self.timings["flow"] += time.perf_counter() - tf
            init = self._predict_pose()
            if admit:
                if undo is not None:  # a keyframe's BA moves the window: keep a copy of everything it changes
                    undo["state"] = self._snapshot()
                result = self._start_keyframe(idx, init, disp_sens, disp_init, mask_cells)
            else:
                result = self._track_non_keyframe(idx, last, init, mask_cells)
            self._undo = undo
        self._spent(t_start, flow0, ba0)
        self.timings["frames"] += 1
        return result

    def complete_keyframe(self, index: int, static: Optional[Tensor]) -> CoarseResult:
        """Finish the keyframe :meth:`track` returned with ``needs_mask``: ``static [H, W]`` (1 static; None = keep
        the one given to track) is its mask for the remaining ``iters1 - 1`` rounds, the redundancy check and the
        ``iters2`` rounds."""
        if self._pending != int(index):
            waits = "no keyframe" if self._pending is None else f"keyframe {self._pending}"
            raise RuntimeError(f"frontend: complete_keyframe({index}) but {waits} waits for its mask")
        t_start = time.perf_counter()
        flow0, ba0 = self.timings["flow"], self.timings["ba"]
        self._pending = None
        if static is not None:
            self.window[index].mask = self.grid.static_cells(static, index)
        result = self._complete_keyframe(index, first_round=1)
        self._spent(t_start, flow0, ba0)
        return result

    def apply(self, update: KeyframeUpdate) -> None:
        """Overwrite a keyframe's pose and/or static mask (later BAs start from / use them); KeyError when
        ``update.index`` is not a keyframe."""
        self._idle("apply")
        kf = self.window[update.index]
        if update.pose_c2w is not None:
            kf.pose_cw = se3.inverse(update.pose_c2w.to(F64).to(self.device))
            if update.prior_info is not None:
                kf.prior_cw, kf.prior_info = kf.pose_cw.clone(), update.prior_info.to(F64).to(self.device)
        if update.static is not None:
            kf.mask = self.grid.static_cells(update.static, update.index)

    def flow_cost(self, index: int, pose_c2w: Optional[Tensor] = None) -> float:
        """The flow evidence on keyframe ``index``'s pose (:meth:`dgslam.frontend.window_ba.WindowBA.flow_cost`,
        1/8-grid px^2), with its pose replaced by ``pose_c2w`` (None = as it is); NaN = no flow evidence."""
        self._idle("flow_cost")
        self.window[index]  # a keyframe, or KeyError
        return self.ba.flow_cost(index, pose_c2w)

    def undo_last(self) -> dict[int, Tensor]:
        """Forget the frame of the last :meth:`track` as if it had never been seen (the SLAM loop judged its pose
        lost; needs that track's ``undoable``; not for the first frame). Returns the window's poses after it."""
        self._idle("undo_last")
        u = self._undo
        if u is None:
            raise RuntimeError("frontend: nothing to undo (undoable not set, the first frame, or undone already)")
        self._undo = None
        idx = u["idx"]
        if "state" in u:  # a keyframe: the state from before its BA (its features were already in the operator)
            self._restore(u["state"])
            self.op.remove_frame(idx)
        else:
            del self.frames[u["frames"]:]
            self.anchors.pop(idx, None)
            self._prev_cw = u["prev_cw"]
        self.filter.last_flow = u["last_flow"]
        return self._window_poses()

    def relocalise(self, frame: Frame, pose_c2w: Tensor, static: Optional[Tensor] = None) -> CoarseResult:
        """Start again at ``frame`` from a pose found by relocalisation (``[4, 4]`` camera-to-world) after tracking
        was lost: the frame becomes a keyframe, pinned (it fixes where what follows lies), and the motion model starts
        from rest. Later keyframes get edges to it and, by the usual proximity rule, to the keyframes before the loss."""
        self._idle("relocalise")
        idx = int(frame.index)
        image, depth, mask_cells, disp_sens, disp_init = self._inputs(frame, static)
        self.op.add_frame(idx, image, depth)
        pose_cw = se3.inverse(pose_c2w.to(F64)).to(self.device)
        self._add_keyframe(idx, pose_cw, disp_sens, disp_init, mask_cells, init_disp=None)
        self.window.pinned.add(idx)
        self._prev_cw = []
        self.filter.last_flow = 0.0
        self._undo = None
        self.ba.release_old_frames(self.op)
        return self._finish(idx, pose_cw, True, 0.0)

    def commit(self, index: int, pose_c2w: Tensor) -> None:
        """Nothing to do: the motion model follows the front end's own poses (a keyframe's refined pose comes by
        :meth:`apply`)."""

    def finish(self, frames: Optional[Iterable[Frame]] = None,
               static_of: Optional[Callable[[Frame], Optional[Tensor]]] = None, threads: int = 1) -> tuple[Tensor, int]:
        """The end of the run: the global BA over all keyframes (``frontend.global_ba``), then, when ``frames`` (the
        tracked frames again, in order) is given, the trajectory filler (:class:`TrajectoryFiller`, ``threads``;
        ``static_of(frame)``: a frame's own [H, W] static mask or None). Returns ([num_frames, 4, 4] float64 cpu
        camera-to-world poses of every tracked frame, in tracking order, the number of frames re-placed)."""
        self._idle("finish")
        self._global_ba_once()
        n = 0
        if frames is not None:
            filler = TrajectoryFiller(self.window, self.anchors, self.frames, self.op, self.grid, self.ba.place)
            n = filler.refill(frames, static_of, threads)
        kposes = self.window.poses_cw()  # the anchored frames follow their keyframes
        out = [se3.inverse(resolve_pose(f, kposes, self.anchors)) for f in self.frames]
        return (torch.stack(out).to(F64).cpu() if out else torch.zeros(0, 4, 4, dtype=F64)), n

    def state_dict(self) -> dict:
        """The front end's state as plain, versioned data (``version`` = :data:`STATE_VERSION`): each part's own
        state (keyframe window, factor graph, motion filter, update operator: not a network's weights), the anchors
        and tracked frames as a few arrays, the motion model and the timings. Taken between frames (an undo copy is
        not part of it); the tensors are the live ones, not copies."""
        self._idle("state_dict")
        return {"version": STATE_VERSION, "window": self.window.state_dict(), "graph": self.graph.state_dict(),
                "filter": self.filter.state_dict(), "operator": self.op.state_dict(),
                "anchors": pack_anchors(self.anchors), "frames": np.asarray(self.frames, dtype=np.int64),
                "prev_cw": list(self._prev_cw), "timings": dict(self.timings), "global_ba_done": self._global_ba_done}

    def load_state_dict(self, state: dict) -> None:
        """Continue from :meth:`state_dict` (a front end built with the same config and intrinsics); ValueError for a
        state of another version."""
        self._idle("load_state_dict")
        version = state.get("version") if isinstance(state, dict) else None
        if version != STATE_VERSION:
            raise ValueError(f"frontend: a state of version {version} cannot be loaded by this front end (version "
                             f"{STATE_VERSION})")
        self.window.load_state_dict(state["window"])
        self.graph.load_state_dict(state["graph"])
        self.filter.load_state_dict(state["filter"])
        self.op.load_state_dict(state["operator"])
        self.anchors = unpack_anchors(state["anchors"])
        self.frames = [int(f) for f in np.asarray(state["frames"], dtype=np.int64).tolist()]
        self._prev_cw = list(state["prev_cw"])
        self.timings.clear()
        self.timings.update(state["timings"])
        self._global_ba_done = bool(state["global_ba_done"])
        self._undo = None

    # ------------------------------------------------------------------ read-only views (tools, tests)
    def keyframe_ids(self) -> list[int]:
        """Frame indices of the keyframes of the current window (oldest first)."""
        return self.window.window()

    def all_keyframe_ids(self) -> list[int]:
        """Frame indices of every keyframe kept so far (oldest first)."""
        return list(self.window.order)

    def keyframe_pose(self, frame_idx: int) -> Tensor:
        """[4, 4] float64 camera-to-world pose of keyframe ``frame_idx``."""
        return se3.inverse(self.window[frame_idx].pose_cw)

    def keyframe_depth(self, frame_idx: int) -> Tensor:
        """[h, w] float64 DEPTH in metres (1 / the BA's inverse depth) of keyframe ``frame_idx`` on the 1/8 grid."""
        return 1.0 / self.window[frame_idx].disp

    def edges(self) -> EdgeData:
        """Edges of the last update round (frame indices, targets, weights, induced coords)."""
        if self.graph.last is None:
            z = torch.zeros(0, dtype=torch.long, device=self.device)
            e = torch.zeros(0, self.grid.h, self.grid.w, 2, device=self.device)
            return EdgeData(z, z, e, e, e)
        return self.graph.last

    def frame_indices(self) -> list[int]:
        """Frame indices of every tracked frame, in the order of :meth:`finish`'s rows."""
        return list(self.frames)

    # ------------------------------------------------------------------ per-frame work
    def _idle(self, call: str) -> None:
        if self._pending is not None:
            raise RuntimeError(f"frontend: {call}() while keyframe {self._pending} waits for complete_keyframe()")

    def _spent(self, t_start: float, flow0: float, ba0: float) -> None:
        spent = time.perf_counter() - t_start
        self.timings["other"] += spent - (self.timings["flow"] - flow0) - (self.timings["ba"] - ba0)

    def _inputs(self, frame: Frame, static: Optional[Tensor]) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        if self.frames and int(frame.index) <= self.frames[-1]:
            raise ValueError(f"frontend: frame index {frame.index} after {self.frames[-1]}; indices must increase")
        return self.grid.inputs(frame, static)

    def _predict_pose(self) -> Tensor:
        last = self._prev_cw[-1]
        if self.cfg.motion_model == "constant_velocity" and len(self._prev_cw) >= 2:
            return se3.extrapolate_constant_velocity(self._prev_cw[-2], last)
        return last.clone()

    def _window_poses(self) -> dict[int, Tensor]:
        ids = self.keyframe_ids()  # one transfer to the host for the window (each pose its own tensor there)
        poses = torch.stack([self.keyframe_pose(k) for k in ids]).to(F64).cpu() if ids else []
        return {k: P.clone() for k, P in zip(ids, poses)}

    def _finish(self, idx: int, pose_cw: Tensor, is_kf: bool, flow: float, dropped: tuple[int, ...] = ()) -> CoarseResult:
        pose_cw = se3.orthonormalize(pose_cw)
        self.frames.append(idx)
        self._prev_cw = (self._prev_cw + [pose_cw])[-2:]
        return CoarseResult(idx, se3.inverse(pose_cw).to(F64).cpu(), is_kf, False, self._window_poses(), dropped, flow)

    def _add_keyframe(
        self, idx: int, pose_cw: Tensor, disp_sens: Tensor, disp_init: Tensor, mask: Tensor, init_disp: Optional[float]
    ) -> None:
        """Store a keyframe; cells without sensor depth start at ``init_disp`` (default: the frame's mean)."""
        if init_disp is None:
            valid = disp_init > 0
            init_disp = float(disp_init[valid].mean()) if bool(valid.any()) else 1.0
        disp = torch.where(disp_init > 0, disp_init, torch.full_like(disp_init, init_disp))
        self.window.add(idx, FrontendKeyframe(pose_cw=pose_cw, disp=disp, disp_sens=disp_sens, mask=mask))

    def _track_non_keyframe(self, idx: int, last: int, init_cw: Tensor, mask: Tensor) -> CoarseResult:
        """Pose-only BA of the frame against the last keyframe's cells, then anchor it there."""
        pose = self.ba.place(self.op, idx, last, init_cw, mask)
        self.op.remove_frame(idx)
        self.anchors[idx] = anchor_of(pose, self.window.kf[last].pose_cw, last)
        return self._finish(idx, pose, False, self.filter.last_flow)

    def _start_keyframe(self, idx: int, init_cw: Tensor, disp_sens: Tensor, disp_init: Tensor, mask: Tensor
                        ) -> CoarseResult:
        """A new keyframe: stored, its edges proposed, its first round run (then it waits for its mask)."""
        prev = self.window.kf[self.window.order[-1]]
        self._add_keyframe(idx, init_cw, disp_sens, disp_init, mask, init_disp=float(prev.disp.mean()))
        self.ba.propose_edges(self.op)
        if self.cfg.iters1 < 1:
            return self._complete_keyframe(idx, first_round=0)
        self.ba.round(self.op)
        self._pending = idx
        pose = torch.as_tensor(self.keyframe_pose(idx)).to(F64).cpu()
        return CoarseResult(idx, pose, True, True, self._window_poses(), (), self.filter.last_flow)

    def _complete_keyframe(self, idx: int, first_round: int) -> CoarseResult:
        """Rounds ``first_round..iters1-1``, the redundancy check of the second-newest keyframe, ``iters2`` rounds."""
        for _ in range(first_round, self.cfg.iters1):
            self.ba.round(self.op)
        removed = self.ba.drop_redundant(self.op)
        if removed is not None:
            self.anchors[removed[0]] = removed[1]
        else:
            for _ in range(self.cfg.iters2):
                self.ba.round(self.op)
        if 3 <= len(self.window.order) <= self.cfg.init_keyframes:  # start-up: the first keyframes, jointly
            self.ba.global_ba(self.op)
        self.ba.release_old_frames(self.op)
        dropped = () if removed is None else (removed[0],)
        return self._finish(idx, self.window.kf[idx].pose_cw, True, self.filter.last_flow, dropped)

    def _pin_keyframe(self, frame_idx: int) -> None:
        """Hold keyframe ``frame_idx``'s pose fixed in every later BA (the loop's ``tracking.write_back: pin``)."""
        self.window[frame_idx]
        self.window.pinned.add(frame_idx)

    def _global_ba_once(self) -> None:
        """The global BA over all keyframes (``frontend.global_ba``), once; :meth:`finish` runs it first."""
        if self._global_ba_done:
            return
        self._global_ba_done = True
        if self.cfg.global_ba and len(self.window.order) > 2:
            self.ba.global_ba(self.op)

    # ------------------------------------------------------------------ the undo copy
    def _snapshot(self) -> dict:
        """What a keyframe's BA changes, copied: the window, graph and operator states (deep copies), the per-frame
        histories (shallow: they only grow, and their tensors are replaced, never changed in place), the motion model."""
        parts = {"window": self.window.state_dict(), "graph": self.graph.state_dict(), "operator": self.op.state_dict(),
                 "prev_cw": list(self._prev_cw)}
        return {**copy.deepcopy(parts), "anchors": dict(self.anchors), "frames": list(self.frames),
                "global_ba_done": self._global_ba_done}

    def _restore(self, snap: dict) -> None:
        for part, name in ((self.window, "window"), (self.graph, "graph"), (self.op, "operator")):
            part.load_state_dict(snap[name])
        self._prev_cw, self.anchors, self.frames = snap["prev_cw"], snap["anchors"], snap["frames"]
        self._global_ba_done = snap["global_ba_done"]
