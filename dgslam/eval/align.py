"""Trajectory alignment: Umeyama's closed form (SE(3), or Sim(3) with scale), and Horn's as a reference.

Umeyama, "Least-squares estimation of transformation parameters between two point patterns",
TPAMI 1991: ``dst ~= s R src + t`` minimising the summed squared distances.
"""
from __future__ import annotations

from typing import Literal

import numpy as np

Align = Literal["se3", "sim3", "none"]


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = False) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares ``(R [3, 3], t [3], s)`` with ``dst ~= s * R @ src + t``.

    Args:
        src, dst: ``[N, 3]`` corresponding points (metres), N >= 3 and not all collinear for a unique R.
        with_scale: estimate ``s`` (Sim(3)); otherwise ``s = 1`` (SE(3)).
    """
    src = np.asarray(src, np.float64)
    dst = np.asarray(dst, np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3:
        raise ValueError(f"umeyama needs two [N, 3] arrays, got {src.shape} and {dst.shape}")
    n = src.shape[0]
    if n < 3:
        raise ValueError(f"alignment needs at least 3 matched poses, got {n}")
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.T @ xs / n
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1
    R = U @ S @ Vt
    var_s = (xs**2).sum() / n
    s = float(np.trace(np.diag(D) @ S) / var_s) if with_scale else 1.0
    t = mu_d - s * R @ mu_s
    return R, t, s


def horn(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Horn's quaternion method (JOSA A 1987) for ``dst ~= R @ src + t``: an independent check of :func:`umeyama`."""
    src = np.asarray(src, np.float64)
    dst = np.asarray(dst, np.float64)
    mu_s, mu_d = src.mean(0), dst.mean(0)
    M = (src - mu_s).T @ (dst - mu_d)
    Sxx, Sxy, Sxz, Syx, Syy, Syz, Szx, Szy, Szz = M.ravel()
    N = np.array(
        [
            [Sxx + Syy + Szz, Syz - Szy, Szx - Sxz, Sxy - Syx],
            [Syz - Szy, Sxx - Syy - Szz, Sxy + Syx, Szx + Sxz],
            [Szx - Sxz, Sxy + Syx, -Sxx + Syy - Szz, Syz + Szy],
            [Sxy - Syx, Szx + Sxz, Syz + Szy, -Sxx - Syy + Szz],
        ]
    )
    w, V = np.linalg.eigh(N)
    q0, qx, qy, qz = V[:, np.argmax(w)]
    R = np.array(
        [
            [q0 * q0 + qx * qx - qy * qy - qz * qz, 2 * (qx * qy - q0 * qz), 2 * (qx * qz + q0 * qy)],
            [2 * (qy * qx + q0 * qz), q0 * q0 - qx * qx + qy * qy - qz * qz, 2 * (qy * qz - q0 * qx)],
            [2 * (qz * qx - q0 * qy), 2 * (qz * qy + q0 * qx), q0 * q0 - qx * qx - qy * qy + qz * qz],
        ]
    )
    return R, mu_d - R @ mu_s


def alignment(src: np.ndarray, dst: np.ndarray, align: Align) -> tuple[np.ndarray, np.ndarray, float]:
    """``(R, t, s)`` for ``align`` = se3 | sim3 | none (identity)."""
    if align == "none":
        return np.eye(3), np.zeros(3), 1.0
    if align not in ("se3", "sim3"):
        raise ValueError(f"align must be se3, sim3 or none, got {align!r}")
    return umeyama(src, dst, with_scale=align == "sim3")


def apply_alignment(poses: np.ndarray, R: np.ndarray, t: np.ndarray, s: float) -> np.ndarray:
    """Map camera-to-world ``poses [N, 4, 4]`` by the similarity ``x -> s R x + t`` (rotation part stays orthonormal)."""
    out = np.array(poses, np.float64)
    out[:, :3, :3] = R[None] @ out[:, :3, :3]
    out[:, :3, 3] = s * out[:, :3, 3] @ R.T + t
    return out
