"""The browser page of a run (viser): the Gaussian map as splats, trajectories, camera frustums, images, numbers.

:class:`MapViewer` is only the page: it draws what it is given (numpy arrays) and knows nothing of the SLAM loop.
``dgslam/viz/live.py`` feeds it from a running SLAM (throttled, off the loop's thread); ``dgslam view RUN_DIR``
(``dgslam/cli/view.py``) from a finished run folder.

Scene (world frame of the run, metres; cameras in the OpenCV convention, as viser's frustums):

* ``/map``            the Gaussians (centres, covariances ``R diag(s^2) R^T``, DC colour, opacity);
* ``/trajectory``     the estimated camera path (blue), ``/ground_truth`` (grey) when the sequence has one;
* ``/camera``         the current frustum (red), ``/keyframes/<k>`` a frustum per keyframe (blue, small);

and a panel: numbers (``frames``, ``frames/s``, ``keyframes``, ``Gaussians``, ``ATE so far``; each line reads
``name: value``), the current frame, its motion mask and the map's render from its pose.
"""
from __future__ import annotations

import logging
import socket
from typing import Optional

import numpy as np
import torch
from scipy.spatial.transform import Rotation

log = logging.getLogger("dgslam.viz")

SH_C0 = 0.28209479177387814


def gaussians_for_viser(means: np.ndarray, scales: np.ndarray, quats_xyzw: np.ndarray, opacity: np.ndarray,
                        sh_dc: np.ndarray, max_count: Optional[int] = None) -> dict:
    """The map's activated parameters -> viser's splat arrays.

    means ``[N, 3]``, scales ``[N, 3]`` (standard deviations, m), quats_xyzw ``[N, 4]`` (unit), opacity ``[N]`` in
    (0, 1), sh_dc ``[N, 3]`` -> ``centers [M, 3]``, ``covariances [M, 3, 3]`` (``R diag(s^2) R^T``), ``rgbs [M, 3]`` in
    [0, 1] (``0.5 + C0 * dc``), ``opacities [M, 1]``; ``max_count``: keep the most opaque ``M`` (None = all).
    """
    n = len(means)
    idx = np.arange(n)
    if max_count is not None and n > max_count:
        idx = np.argsort(-opacity)[:max_count]
    R = Rotation.from_quat(quats_xyzw[idx]).as_matrix() if len(idx) else np.zeros((0, 3, 3))
    s2 = scales[idx] ** 2
    cov = np.einsum("nij,nj,nkj->nik", R, s2, R)
    rgb = np.clip(0.5 + SH_C0 * sh_dc[idx], 0.0, 1.0)
    return {"centers": means[idx].astype(np.float32), "covariances": cov.astype(np.float32),
            "rgbs": rgb.astype(np.float32), "opacities": opacity[idx, None].astype(np.float32)}


def snapshot_map(gmap, max_count: Optional[int] = None) -> Optional[dict]:
    """Copies of a :class:`dgslam.gaussians.map.GaussianMap`'s arrays for :meth:`MapViewer.set_map` (None when the
    map is empty). Call it where the map is not being changed (the mapping worker's thread)."""
    if len(gmap) == 0:
        return None
    with torch.no_grad():
        return gaussians_for_viser(gmap.means.detach().cpu().numpy().astype(np.float64),
                                   gmap.scales.detach().cpu().numpy().astype(np.float64),
                                   gmap.rotations.detach().cpu().numpy().astype(np.float64),
                                   gmap.opacities.detach().cpu().numpy().astype(np.float64),
                                   gmap.sh_dc.detach()[:, 0].cpu().numpy().astype(np.float64), max_count)


def _wxyz(c2w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    q = Rotation.from_matrix(c2w[:3, :3]).as_quat()  # xyzw
    return np.array([q[3], q[0], q[1], q[2]]), np.asarray(c2w[:3, 3], np.float64)


def _u8(img: np.ndarray) -> np.ndarray:
    a = np.asarray(img)
    if a.dtype != np.uint8:
        a = (np.clip(a, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, 2)
    return np.ascontiguousarray(a)


class ViewerPortBusy(OSError):
    """The port asked for is taken (a user error: one line, exit 2)."""


def check_port(host: str, port: int) -> None:
    """:class:`ViewerPortBusy` when ``host:port`` cannot be listened on (``port`` 0 = any free one: always fine).
    viser would quietly move to the next free port; a user who asked for one gets told instead."""
    if int(port) == 0:
        return
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((host, int(port)))
        except OSError as e:
            raise ViewerPortBusy(f"viewer port {port} on {host} is in use ({e.strerror}): pass another port, or 0 "
                                 f"for a free one") from None


class MapViewer:
    """A viser server on ``host:port`` with the scene and panel above (``port`` 0 = any free port, see
    :attr:`port`). Methods are safe to call from one thread at a time (``dgslam/viz/live.py`` uses one)."""

    def __init__(self, port: int = 8080, host: str = "127.0.0.1", title: str = "dgslam",
                 fov_y: float = 0.8, aspect: float = 4 / 3):
        import viser

        check_port(host, port)
        self.server = viser.ViserServer(host=host, port=port, label=title, verbose=False)
        self.fov_y, self.aspect = fov_y, aspect
        self.server.gui.add_markdown(f"**{title}**")
        self._stats = self.server.gui.add_markdown("waiting for the first frame")
        self._images = {}
        blank = np.zeros((60, 80, 3), np.uint8)
        for name in ("frame", "motion mask", "render"):
            self._images[name] = self.server.gui.add_image(blank, label=name, format="jpeg")
        self._keyframes: dict[int, object] = {}
        self._framed = False
        self._map = None
        self.map_size = 0
        self.keyframe_count = 0

    @property
    def port(self) -> int:
        return int(self.server.get_port())

    @property
    def url(self) -> str:
        return f"http://{self.server.get_host()}:{self.port}"

    def set_camera_model(self, fov_y: float, aspect: float) -> None:
        self.fov_y, self.aspect = float(fov_y), float(aspect)

    # ------------------------------------------------------------------ scene
    def set_map(self, splats: Optional[dict]) -> None:
        """``splats``: :func:`gaussians_for_viser`'s dict (None: no change)."""
        if splats is None:
            return
        self._map = self.server.scene.add_gaussian_splats("/map", **splats)
        self.map_size = len(splats["centers"])

    def set_trajectory(self, positions: np.ndarray, name: str = "trajectory", color=(40, 90, 220)) -> None:
        """``positions [n, 3]`` as a polyline (fewer than 2: nothing)."""
        p = np.asarray(positions, np.float32)
        if len(p) < 2:
            return
        seg = np.stack([p[:-1], p[1:]], 1)
        self.server.scene.add_line_segments(f"/{name}", seg, np.array(color, np.uint8), thickness=2.0,
                                            thickness_units="screen")

    def frame_view(self, c2w: np.ndarray, distance: float = 1.5) -> None:
        """The page's starting view: behind and above the camera ``c2w`` (OpenCV axes), looking where it looks,
        with its up (-y) as the scene's up."""
        P = np.asarray(c2w, np.float64)
        c, x, y, z = P[:3, 3], P[:3, 0], P[:3, 1], P[:3, 2]
        self.server.scene.set_up_direction(tuple(-y))
        self.server.initial_camera.position = tuple(c - distance * z - 0.5 * distance * y)
        self.server.initial_camera.look_at = tuple(c + distance * z)
        self._framed = True

    def set_current_camera(self, c2w: np.ndarray, image: Optional[np.ndarray] = None) -> None:
        if not self._framed:
            self.frame_view(c2w)
        wxyz, pos = _wxyz(np.asarray(c2w, np.float64))
        self.server.scene.add_camera_frustum("/camera", fov=self.fov_y, aspect=self.aspect, scale=0.15,
                                             color=(220, 40, 40), wxyz=wxyz, position=pos, thickness=3.0,
                                             thickness_units="screen",
                                             image=None if image is None else _u8(image)[::2, ::2], format="jpeg")

    def set_keyframes(self, poses: dict[int, np.ndarray]) -> None:
        """Frustums of every keyframe ``{frame index: c2w [4, 4]}`` (moved where they already exist)."""
        for k, P in poses.items():
            wxyz, pos = _wxyz(np.asarray(P, np.float64))
            h = self._keyframes.get(k)
            if h is None:
                self._keyframes[k] = self.server.scene.add_camera_frustum(
                    f"/keyframes/{k}", fov=self.fov_y, aspect=self.aspect, scale=0.06, color=(40, 90, 220),
                    wxyz=wxyz, position=pos, thickness=1.5, thickness_units="screen")
            else:
                h.wxyz, h.position = wxyz, pos
        for k in [k for k in self._keyframes if k not in poses]:
            self._keyframes.pop(k).remove()
        self.keyframe_count = len(poses)

    # ------------------------------------------------------------------ panel
    def set_images(self, frame: Optional[np.ndarray] = None, mask: Optional[np.ndarray] = None,
                   render: Optional[np.ndarray] = None) -> None:
        for name, img in (("frame", frame), ("motion mask", mask), ("render", render)):
            if img is not None:
                self._images[name].image = _u8(img)

    def set_stats(self, stats: dict) -> None:
        """``{name: value}`` as ``name: value`` lines (floats with 2 decimals)."""
        lines = []
        for k, v in stats.items():
            lines.append(f"{k}: {v:.2f}" if isinstance(v, float) else f"{k}: {v}")
        self._stats.content = "  \n".join(lines)

    def close(self) -> None:
        try:
            self.server.stop()
        except Exception as e:  # noqa: BLE001 - closing must not fail a run
            log.debug("viewer stop: %s", e)
