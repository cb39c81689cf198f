"""Open a finished run folder in the browser viewer (viser): the map, the trajectories, the keyframes with their
input, motion mask and render, and a slider over the keyframes.

Examples:
  dgslam view output/synthetic_walking_xyz                 # http://127.0.0.1:8080, until Ctrl-C
  dgslam view output/run --port 8090 --seconds 60

Reads map.ply, traj_est.txt, traj_gt.txt (when the run had ground truth), traj_keyframes.txt, metrics.json and
keyframes/<frame>_{input,mask,render}.png of the folder.
"""
from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np

from dgslam.eval import read_trajectory
from dgslam.gaussians.map import GaussianMap
from dgslam.viz.viewer import MapViewer, ViewerPortBusy, snapshot_map


class RunView:
    """A finished run folder on a :class:`dgslam.viz.viewer.MapViewer` page."""

    def __init__(self, run_dir: str | Path, port: int = 8080, host: str = "127.0.0.1", max_splats: int = 300_000):
        import imageio.v3 as iio

        self.dir = Path(run_dir)
        if not (self.dir / "metrics.json").is_file():
            raise FileNotFoundError(f"{self.dir}: not a run folder (no metrics.json)")
        m = json.loads((self.dir / "metrics.json").read_text())
        self.metrics = m
        self.viewer = v = MapViewer(port=port, host=host, title=f"dgslam: {self.dir.name}")
        if (self.dir / "map.ply").is_file():
            v.set_map(snapshot_map(GaussianMap.import_ply(self.dir / "map.ply"), max_splats))
        for name, color in (("traj_gt.txt", (120, 120, 120)), ("traj_est.txt", (40, 90, 220))):
            if (self.dir / name).is_file():
                v.set_trajectory(read_trajectory(self.dir / name).poses[:, :3, 3],
                                 "ground_truth" if "gt" in name else "trajectory", color)
        # keyframe frame index -> pose (traj_keyframes.txt rows in keyframe order = metrics' keyframe_dynamic order)
        self.kf_pose: dict[int, np.ndarray] = {}
        kd = m.get("keyframe_dynamic") or []
        if (self.dir / "traj_keyframes.txt").is_file():
            tk = read_trajectory(self.dir / "traj_keyframes.txt")
            by_t = {round(float(t), 6): P for t, P in zip(tk.timestamps, tk.poses)}
            for k, t, _ in kd:
                P = by_t.get(round(float(t), 6))
                if P is not None:
                    self.kf_pose[int(k)] = P
        v.set_keyframes(self.kf_pose)
        if self.kf_pose:
            v.frame_view(self.kf_pose[min(self.kf_pose)])
        self.images = sorted({int(p.name.split("_")[0]) for p in (self.dir / "keyframes").glob("*_input.png")})
        self._iio = iio
        stats = {"frames": m.get("frames"), "keyframes": m.get("keyframes"), "Gaussians": m.get("num_gaussians"),
                 "status": m.get("status")}
        if m.get("ate_rmse_m") is not None:
            stats["ATE (cm)"] = m["ate_rmse_m"] * 100
        if m.get("psnr") is not None:
            stats["PSNR (dB)"] = m["psnr"]
        v.set_stats(stats)
        if self.images:
            self.slider = v.server.gui.add_slider("keyframe", 0, len(self.images) - 1, 1, 0)
            self.slider.on_update(lambda _: self.show(self.images[int(self.slider.value)]))
            self.show(self.images[0])

    def show(self, k: int) -> None:
        """Keyframe ``k``'s input, mask and render in the panel, and the red frustum at its pose."""
        imgs = {}
        for kind in ("input", "mask", "render"):
            p = self.dir / "keyframes" / f"{k:06d}_{kind}.png"
            imgs[kind] = self._iio.imread(p) if p.is_file() else None
        self.viewer.set_images(frame=imgs["input"], mask=imgs["mask"], render=imgs["render"])
        if k in self.kf_pose:
            self.viewer.set_current_camera(self.kf_pose[k], imgs["input"])

    @property
    def url(self) -> str:
        return self.viewer.url

    def close(self) -> None:
        self.viewer.close()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="dgslam view", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir", type=Path, help="a run folder (dgslam run ... --out DIR)")
    ap.add_argument("--port", type=int, default=8080, help="HTTP port on 127.0.0.1 (default 8080; 0 = a free one)")
    ap.add_argument("--host", default="127.0.0.1", help="address to listen on (0.0.0.0 for other machines)")
    ap.add_argument("--seconds", type=float, default=-1, help="serve this long, then exit (default: until Ctrl-C)")
    args = ap.parse_args(argv)
    try:
        view = RunView(args.run_dir, port=args.port, host=args.host)
    except (FileNotFoundError, ViewerPortBusy) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # Ctrl-C while the folder loads
        return 130
    # an explicit handler, as `dgslam run` has: Python's default Ctrl-C handling is not installed in a process started
    # with SIGINT ignored (a background job of a non-interactive shell, some service managers). It is in place before
    # the ready line is printed, so a Ctrl-C sent as soon as that line appears is never lost
    stop = threading.Event()
    old = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    print(f"viewer: {view.url}  ({args.run_dir}; Ctrl-C to stop)", flush=True)
    end = time.monotonic() + args.seconds if args.seconds >= 0 else float("inf")
    try:
        while time.monotonic() < end and not stop.is_set():
            stop.wait(0.5)
    except KeyboardInterrupt:
        pass
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        view.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
