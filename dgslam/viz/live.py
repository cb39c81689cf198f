"""Feeds :class:`dgslam.viz.viewer.MapViewer` from a running SLAM without slowing it down.

The loop calls :meth:`LiveViewer.after_frame` after each frame. It does almost nothing: every ``interval_s`` it
takes copies of the small things (trajectory positions, keyframe poses, the frame, its motion mask, the counts) and
hands them to the viewer's own thread; after a new keyframe, at most every ``map_interval_s``, it queues a task on
the mapping worker (which owns the map, so the copy is consistent) that copies the Gaussians (at most
``max_splats``, the most opaque) and renders the map at the frame's pose. The viewer thread sends everything to the
browser. Measured cost: BENCHMARKS.md "Viewer".

Ground truth, where the sequence has it, is shown and scored (ATE so far, SE(3)-aligned), never given to SLAM.
"""
from __future__ import annotations

import logging
import queue
import threading
import time
from pathlib import Path
from typing import Optional

import numpy as np
import torch

from dgslam.eval.ate import ate
from dgslam.eval.trajectory import Trajectory
from dgslam.viz.viewer import MapViewer, snapshot_map

log = logging.getLogger("dgslam.viz")


class LiveViewer:
    """The live page of one run (``port``: the HTTP port on ``host``).

    ``gt``: the ground truth (:class:`dgslam.eval.trajectory.Trajectory`, display and the "ATE so far" score
    only) or None; ``intr``: the run's camera intrinsics (frustum shape); ``max_dt``: seconds, the score's
    timestamp association tolerance (``eval.max_dt``).
    """

    def __init__(self, port: int = 8080, host: str = "127.0.0.1", gt=None, intr=None, max_dt: float = 0.02,
                 interval_s: float = 1.0, map_interval_s: float = 3.0, max_splats: int = 200_000,
                 title: str = "dgslam: live run"):
        self.viewer = MapViewer(port=port, host=host, title=title)
        if intr is not None:
            self.viewer.set_camera_model(2 * np.arctan(intr.height / (2 * intr.fy)), intr.width / intr.height)
        self.interval_s, self.map_interval_s, self.max_splats = interval_s, map_interval_s, max_splats
        self.gt, self.max_dt = gt, max_dt
        if gt is not None:
            gt_pos = gt.positions[np.isfinite(gt.poses).all(axis=(1, 2))]
            if len(gt_pos) >= 2:
                self.viewer.set_trajectory(gt_pos, "ground_truth", color=(120, 120, 120))
        self._q: "queue.Queue[Optional[tuple]]" = queue.Queue()
        self._last = 0.0
        self._last_map = 0.0
        self._map_keyframes = -1
        self._t0 = time.perf_counter()
        self._n0: Optional[int] = None
        self.updates = 0  # frames sent (for tests and the benchmark)
        self.map_updates = 0
        self._thread = threading.Thread(target=self._serve, name="dgslam-viewer", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return self.viewer.url

    # ------------------------------------------------------------------ the loop's side (cheap)
    def after_frame(self, slam, frame) -> None:
        now = time.perf_counter()
        if self._n0 is None:
            self._n0, self._t0 = slam.num_frames - 1, now
        if now - self._last < self.interval_s:
            return
        self._last = now
        t, P = slam.current_trajectory()
        kf = {k: P_.detach().cpu().numpy().copy() for k, P_ in slam.keyframe_poses().items()}
        mask = slam.dynamic_mask(frame.index)
        mask_of = frame.index
        order = slam.keyframe_order()
        if mask is None and order:
            mask_of = order[-1]
            mask = slam.dynamic_mask(mask_of)
        pose = P[-1].copy() if (len(P) and slam.has_pose(frame.index)) else None
        stats = {"frames": slam.num_frames, "frames/s": (slam.num_frames - self._n0) / max(now - self._t0, 1e-9),
                 "keyframes": slam.num_keyframes, "Gaussians": int(slam.map_size),
                 "tracking": "lost" if slam.lost else "ok"}
        self._q.put(("frame", t.copy(), P[:, :3, 3].copy() if len(P) else np.zeros((0, 3)), kf, pose,
                     np.asarray(frame.rgb), None if mask is None else mask.cpu().numpy().copy(), mask_of, stats))
        if pose is not None and slam.num_keyframes != self._map_keyframes and now - self._last_map >= self.map_interval_s:
            self._last_map = now
            self._map_keyframes = slam.num_keyframes
            slam.on_map(lambda view, p=torch.as_tensor(pose): self._map_task(view, p), "viewer map copy")

    def _map_task(self, view, pose: torch.Tensor) -> None:
        """On the mapping worker: a consistent copy of the map and its render at ``pose`` (``view``: the map side's
        :class:`~dgslam.slam.map_side.MapView`)."""
        splats = snapshot_map(view.gmap, self.max_splats)
        render = None
        if splats is not None:
            with torch.no_grad():
                render = view.mapper.render(pose).color.permute(1, 2, 0).clamp(0, 1).cpu().numpy()
        self._q.put(("map", splats, render))

    def finished(self, slam, run_dir=None) -> None:
        """After the run: the final map, trajectory and counts (the page stays up until :meth:`close`)."""
        t, P = slam.current_trajectory()
        kf = {k: P_.detach().cpu().numpy().copy() for k, P_ in slam.keyframe_poses().items()}
        view = slam.map_view()
        splats = snapshot_map(view.gmap, self.max_splats)
        stats = {"frames": slam.num_frames, "keyframes": slam.num_keyframes, "Gaussians": view.size,
                 "tracking": "finished"}
        self._q.put(("frame", t, P[:, :3, 3] if len(P) else np.zeros((0, 3)), kf, None, None, None, None, stats))
        self._q.put(("map", splats, None))
        self.flush()

    def flush(self, timeout: float = 30.0) -> None:
        """Wait until everything queued so far is on the page."""
        done = threading.Event()
        self._q.put(("flush", done))
        done.wait(timeout)

    def close(self) -> None:
        self._q.put(None)
        self._thread.join(timeout=10)
        self.viewer.close()

    # ------------------------------------------------------------------ the viewer thread
    def _serve(self) -> None:
        while True:
            item = self._q.get()
            if item is None:
                return
            try:
                self._apply(item)
            except Exception as e:  # noqa: BLE001 - a display error must never stop the run
                log.warning("viewer update failed: %s: %s", type(e).__name__, e)

    def _apply(self, item: tuple) -> None:
        kind = item[0]
        v = self.viewer
        if kind == "flush":
            item[1].set()
        elif kind == "map":
            _, splats, render = item
            v.set_map(splats)
            if render is not None:
                v.set_images(render=render)
            self.map_updates += 1
        elif kind == "frame":
            _, t, pos, kf, pose, rgb, mask, mask_of, stats = item
            v.set_trajectory(pos)
            v.set_keyframes(kf)
            if pose is not None:
                v.set_current_camera(pose, rgb)
            if rgb is not None:
                v.set_images(frame=rgb, mask=None if mask is None else mask.astype(np.float32))
            ate = self._ate_so_far(t, pos)
            if ate is not None:
                stats = dict(stats, **{"ATE so far (cm)": ate * 100})
            v.set_stats(stats)
            self.updates += 1

    def _ate_so_far(self, t: np.ndarray, pos: np.ndarray) -> Optional[float]:
        """RMSE (m) of the positions so far against the ground truth: the evaluator's SE(3)-aligned ATE."""
        if self.gt is None or len(t) < 3:
            return None

        poses = np.tile(np.eye(4), (len(t), 1, 1))
        poses[:, :3, 3] = pos
        try:
            r = ate(self.gt, Trajectory(np.asarray(t, np.float64), poses), "se3", self.max_dt)
        except ValueError:  # nothing matched yet
            return None
        return float(r.stats["rmse"]) if r.stats["n"] >= 3 else None


class RunViewer:
    """``dgslam run --viewer``'s hooks into a run (:func:`dgslam.slam.run.run_from_config`'s ``viewer``): the live page
    of the run on ``port`` (0 = a free one), ground truth shown where the sequence has it (display and scoring only),
    kept up ``wait`` seconds after the run (``inf``: until Ctrl-C). ``on_url(url)`` is told where the page is."""

    def __init__(self, port: int, wait: float = 0.0, on_url=None):
        self.port, self.wait, self.on_url = port, wait, on_url

    def __call__(self, seq, slam) -> "RunViewer":
        gt = Trajectory.from_ground_truth(seq.ground_truth) if seq.ground_truth is not None else None
        self.live = LiveViewer(port=self.port, gt=gt, intr=slam.intr, max_dt=slam.cfg.eval.max_dt,
                               title=f"dgslam: {Path(str(seq.path)).name}")
        log.info("viewer: %s", self.live.url)
        if self.on_url is not None:
            self.on_url(self.live.url)
        return self

    @property
    def url(self) -> str:
        return self.live.url

    def after_frame(self, slam, frame) -> None:
        self.live.after_frame(slam, frame)

    def finished(self, slam) -> None:
        self.live.finished(slam)
        hold(self.wait)

    def close(self) -> None:
        self.live.close()


def hold(seconds: float) -> None:
    """Keep the page up ``seconds`` (``inf``: until Ctrl-C)."""
    if seconds <= 0:
        return
    end = time.monotonic() + seconds
    try:
        while time.monotonic() < end:
            time.sleep(min(0.5, max(0.0, end - time.monotonic())))
    except KeyboardInterrupt:
        pass
