"""Ground truth for training the update operator: the flow the camera's motion induces between two frames.

For frame pair (i, j) with camera-to-world poses ``T_wi``, ``T_wj`` and frame i's depth, pixel ``p`` of frame i goes
to ``pi(T_jw T_wi pi^-1(p, d_i(p)))`` in frame j. It is *valid* where frame i has depth, the point lands in front of
camera j and inside its image, and (with frame j's depth) frame j sees that point rather than something in front of
it: ``|d_j(q) - z_j| <= occlusion_tol * z_j`` at the nearest pixel ``q`` (the occlusion test). Pixels of moving
objects (frame i's ``dynamic`` mask) move by more than the camera: the induced flow is not their flow, so they are
*not* valid flow targets; they are where the confidence should be zero (``dgslam/train/losses.py``).

:func:`induced_flow` works on full-resolution pixels; :func:`grid_flow` on the 1/8 grid the update operator works on
(cell ``k`` of row ``r`` is full-resolution pixel ``(8k + 3.5, 8r + 3.5)``, as ``dgslam/eval/flow.py``).
"""
from __future__ import annotations

from typing import Optional

import torch

from dgslam.geometry.camera import Intrinsics, backproject, project

Tensor = torch.Tensor


def relative_pose(T_wi: Tensor, T_wj: Tensor) -> Tensor:
    """``T_ji [4, 4]`` mapping frame-i camera points to frame j (camera-to-world inputs, float64)."""
    return torch.linalg.inv(T_wj.double()) @ T_wi.double()


def induced_flow(depth_i: Tensor, T_wi: Tensor, T_wj: Tensor, intr: Intrinsics, depth_j: Optional[Tensor] = None,
                 dynamic_i: Optional[Tensor] = None, occlusion_tol: float = 0.05, min_depth: float = 0.1
                 ) -> tuple[Tensor, Tensor, Tensor]:
    """Where frame i's pixels go in frame j.

    Args:
        depth_i: ``[H, W]`` metres (0 = none); depth_j: ``[H, W]`` metres of frame j for the occlusion test (None =
            no test); dynamic_i: ``[H, W]`` bool, True on moving objects (excluded from ``valid``).
        T_wi, T_wj: ``[4, 4]`` camera-to-world; intr: the images' intrinsics.
        occlusion_tol: relative depth difference above which the point is occluded in frame j.
    Returns:
        (coords ``[H, W, 2]`` float32 pixel (u, v) in frame j, valid ``[H, W]`` bool, z_j ``[H, W]`` float32 depth
        of the point in camera j).
    """
    if tuple(depth_i.shape) != (intr.height, intr.width):
        raise ValueError(f"depth_i {tuple(depth_i.shape)} does not match the intrinsics' {intr.height}x{intr.width}")
    X = backproject(depth_i.double(), intr)
    uv, z, valid = _land(X, depth_i > 0, T_wi, T_wj, intr, depth_j, occlusion_tol, min_depth)
    if dynamic_i is not None:
        valid &= ~dynamic_i.bool()
    return uv.float(), valid, z.float()


def _land(X: Tensor, has_depth: Tensor, T_wi: Tensor, T_wj: Tensor, intr: Intrinsics, depth_j: Optional[Tensor],
          occlusion_tol: float, min_depth: float) -> tuple[Tensor, Tensor, Tensor]:
    """Frame-i camera points ``X [H, W, 3]`` -> (pixels in frame j ``[..., H, W, 2]``, depth there ``[..., H, W]``,
    valid: had depth, in front, inside the image, and not occluded in ``depth_j``). ``T_wj`` may be a batch
    ``[..., 4, 4]`` of frames j (then without ``depth_j``)."""
    W, H = intr.width, intr.height
    if depth_j is not None and tuple(depth_j.shape) != (H, W):
        raise ValueError(f"depth_j {tuple(depth_j.shape)} does not match the intrinsics' {H}x{W}")
    if depth_j is not None and T_wj.dim() > 2:
        raise ValueError("the occlusion test (depth_j) takes one frame j, not a batch of poses")
    T = relative_pose(T_wi, T_wj)  # [..., 4, 4]
    lead = tuple(T.shape[:-2])
    R_t = T[..., :3, :3].transpose(-1, -2).reshape(*lead, 1, 3, 3)  # broadcast over the rows of X
    uv, z = project(X @ R_t + T[..., :3, 3].reshape(*lead, 1, 1, 3), intr)
    valid = has_depth & (z > min_depth) & torch.isfinite(uv).all(-1)
    valid &= (uv[..., 0] >= 0) & (uv[..., 0] <= W - 1) & (uv[..., 1] >= 0) & (uv[..., 1] <= H - 1)
    if depth_j is not None:
        q = uv.round().long()
        dj = depth_j.double()[q[..., 1].clamp(0, H - 1), q[..., 0].clamp(0, W - 1)]
        valid &= (dj > 0) & ((dj - z).abs() <= occlusion_tol * z)
    return uv, z, valid


def grid_flow(depth_i: Tensor, T_wi: Tensor, T_wj: Tensor, intr: Intrinsics, depth_j: Optional[Tensor] = None,
              dynamic_i: Optional[Tensor] = None, occlusion_tol: float = 0.05, min_depth: float = 0.1
              ) -> tuple[Tensor, Tensor, Tensor]:
    """:func:`induced_flow` at the 1/8 grid's cell centres, in grid units.

    Returns (coords ``[h, w, 2]`` grid (u, v) in frame j, valid ``[h, w]`` bool, dynamic ``[h, w]`` bool: the cell
    centre's pixel is on a moving object) with ``h, w = H // 8, W // 8``. With a batch of poses ``T_wj [G, 4, 4]``
    (and no ``depth_j``) coords and valid are ``[G, h, w, 2]`` and ``[G, h, w]``. The centre ``(8k + 3.5, 8r + 3.5)`` takes
    the sensor depth (and the dynamic label) of pixel ``(8k + 4, 8r + 4)``, half a pixel from it.
    """
    H, W = depth_i.shape
    if (H, W) != (intr.height, intr.width):
        raise ValueError(f"depth_i {(H, W)} does not match the intrinsics' {intr.height}x{intr.width}")
    h, w = H // 8, W // 8
    cu = torch.arange(w, device=depth_i.device) * 8 + 4
    cv = torch.arange(h, device=depth_i.device) * 8 + 4
    d = depth_i[cv][:, cu].double()
    u = (cu.double() - 0.5)[None].expand(h, w)
    v = (cv.double() - 0.5)[:, None].expand(h, w)
    X = torch.stack([(u - intr.cx) / intr.fx * d, (v - intr.cy) / intr.fy * d, d], -1)
    uv, z, valid = _land(X, d > 0, T_wi, T_wj, intr, depth_j, occlusion_tol, min_depth)
    dyn = torch.zeros(h, w, dtype=torch.bool, device=depth_i.device)
    if dynamic_i is not None:
        dyn = dynamic_i.bool()[cv][:, cu]
        valid &= ~dyn
    coords = torch.stack([(uv[..., 0] - 3.5) / 8, (uv[..., 1] - 3.5) / 8], -1)
    return coords.float(), valid, dyn
