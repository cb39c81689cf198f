"""SE(3) for the whole project: the one pose convention, written once.

Conventions (every module follows them):

* A pose is a 4 x 4 homogeneous matrix. ``T_wc`` (camera-to-world) maps camera
  coordinates to world coordinates: ``x_w = R x_c + t``. Trajectories, keyframe
  poses and TUM files hold camera-to-world poses. The renderer takes the inverse,
  ``T_cw`` (world-to-camera, the "view matrix").
* Cameras look along +z, x to the right, y down (OpenCV / TUM).
* A tangent vector ``xi`` has 6 entries ``[v (translation, metres), w (rotation, radians)]``,
  translation first.
* Perturbations are applied on the LEFT: ``T <- exp(xi) @ T``. For the world-to-camera
  pose of the renderer this is a perturbation in the camera frame.
* Quaternions are ``[qx, qy, qz, qw]`` (TUM order), unit norm.

All functions take batched tensors ``[..., 4, 4]`` / ``[..., 6]`` / ``[..., 3]`` and work on
any device and dtype with autograd.
"""
from __future__ import annotations

import torch

Tensor = torch.Tensor


def hat(w: Tensor) -> Tensor:
    """so(3) hat: ``[..., 3] -> [..., 3, 3]`` skew-symmetric, ``hat(w) @ x == cross(w, x)``."""
    z = torch.zeros_like(w[..., 0])
    wx, wy, wz = w[..., 0], w[..., 1], w[..., 2]
    return torch.stack(
        [
            torch.stack([z, -wz, wy], -1),
            torch.stack([wz, z, -wx], -1),
            torch.stack([-wy, wx, z], -1),
        ],
        -2,
    )


def vee(W: Tensor) -> Tensor:
    """Inverse of :func:`hat`: ``[..., 3, 3] -> [..., 3]``."""
    return torch.stack([W[..., 2, 1], W[..., 0, 2], W[..., 1, 0]], -1)


def _so3_coeffs(theta2: Tensor):
    """Taylor-safe A = sin(t)/t, B = (1-cos t)/t^2, C = (t - sin t)/t^3 for theta^2."""
    small = theta2 < 1e-8
    t2 = torch.where(small, torch.ones_like(theta2), theta2)
    t = torch.sqrt(t2)
    A = torch.where(small, 1 - theta2 / 6 + theta2**2 / 120, torch.sin(t) / t)
    B = torch.where(small, 0.5 - theta2 / 24 + theta2**2 / 720, (1 - torch.cos(t)) / t2)
    C = torch.where(small, 1.0 / 6 - theta2 / 120 + theta2**2 / 5040, (t - torch.sin(t)) / (t2 * t))
    return A, B, C


def so3_exp(w: Tensor) -> Tensor:
    """Rodrigues: ``[..., 3]`` axis-angle (radians) -> ``[..., 3, 3]`` rotation."""
    theta2 = (w * w).sum(-1)
    A, B, _ = _so3_coeffs(theta2)
    W = hat(w)
    eye = torch.eye(3, dtype=w.dtype, device=w.device).expand(W.shape)
    return eye + A[..., None, None] * W + B[..., None, None] * (W @ W)


def so3_log(R: Tensor) -> Tensor:
    """``[..., 3, 3]`` rotation -> ``[..., 3]`` axis-angle, valid for angles in [0, pi]."""
    cos = ((R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1) / 2).clamp(-1.0, 1.0)
    theta = torch.acos(cos)
    v = vee(R - R.transpose(-1, -2)) / 2  # = sin(theta) * axis
    sin = torch.sin(theta)
    small = theta < 1e-4
    near_pi = theta > torch.pi - 1e-3
    scale = torch.where(small, 1 + theta**2 / 6, theta / torch.where(small, torch.ones_like(sin), sin))
    w = v * scale[..., None]
    if near_pi.any():
        # Near pi the antisymmetric part vanishes: take the axis from the symmetric part.
        S = (R + R.transpose(-1, -2)) / 2 - cos[..., None, None] * torch.eye(3, dtype=R.dtype, device=R.device)
        d = torch.diagonal(S, dim1=-2, dim2=-1)
        k = d.argmax(-1, keepdim=True)
        col = torch.gather(S, -1, k[..., None, :].expand(S.shape[:-1] + (1,))).squeeze(-1)
        axis = col / col.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        # choose the sign consistent with v
        sgn = torch.sign((axis * v).sum(-1, keepdim=True))
        sgn = torch.where(sgn == 0, torch.ones_like(sgn), sgn)
        w = torch.where(near_pi[..., None], axis * sgn * theta[..., None], w)
    return w


def so3_left_jacobian(w: Tensor) -> Tensor:
    """Left Jacobian ``J_l(w)`` of SO(3): ``[..., 3] -> [..., 3, 3]``."""
    theta2 = (w * w).sum(-1)
    _, B, C = _so3_coeffs(theta2)
    W = hat(w)
    eye = torch.eye(3, dtype=w.dtype, device=w.device).expand(W.shape)
    return eye + B[..., None, None] * W + C[..., None, None] * (W @ W)


def se3_exp(xi: Tensor) -> Tensor:
    """``[..., 6]`` twist ``[v, w]`` -> ``[..., 4, 4]`` pose."""
    v, w = xi[..., :3], xi[..., 3:]
    R = so3_exp(w)
    t = (so3_left_jacobian(w) @ v[..., None])[..., 0]
    return make_pose(R, t)


def se3_log(T: Tensor) -> Tensor:
    """``[..., 4, 4]`` pose -> ``[..., 6]`` twist ``[v, w]`` (inverse of :func:`se3_exp`)."""
    R, t = T[..., :3, :3], T[..., :3, 3]
    w = so3_log(R)
    J = so3_left_jacobian(w)
    v = torch.linalg.solve(J, t[..., None])[..., 0]
    return torch.cat([v, w], -1)


def make_pose(R: Tensor, t: Tensor) -> Tensor:
    """``R [..., 3, 3]``, ``t [..., 3]`` -> ``[..., 4, 4]``."""
    bottom = torch.zeros(R.shape[:-2] + (1, 4), dtype=R.dtype, device=R.device)
    bottom[..., 0, 3] = 1
    top = torch.cat([R, t[..., None]], -1)
    return torch.cat([top, bottom], -2)


def inverse(T: Tensor) -> Tensor:
    """Inverse of a rigid transform ``[..., 4, 4]`` (no general matrix inverse)."""
    R, t = T[..., :3, :3], T[..., :3, 3]
    Rt = R.transpose(-1, -2)
    return make_pose(Rt, -(Rt @ t[..., None])[..., 0])


def transform_points(T: Tensor, x: Tensor) -> Tensor:
    """Apply ``T [..., 4, 4]`` to points ``x [..., N, 3]`` -> ``[..., N, 3]``."""
    R, t = T[..., :3, :3], T[..., :3, 3]
    return x @ R.transpose(-1, -2) + t[..., None, :]


def adjoint(T: Tensor) -> Tensor:
    """Adjoint ``[..., 6, 6]`` for twists ``[v, w]``: ``T exp(xi) T^-1 = exp(Ad_T xi)``."""
    R, t = T[..., :3, :3], T[..., :3, 3]
    Z = torch.zeros_like(R)
    top = torch.cat([R, hat(t) @ R], -1)
    bot = torch.cat([Z, R], -1)
    return torch.cat([top, bot], -2)


def orthonormalize(T: Tensor) -> Tensor:
    """Project the rotation block of ``T [..., 4, 4]`` back onto SO(3) (nearest rotation, by SVD).

    Products of poses drift off SO(3) by rounding, and an extrapolation such as the constant-velocity
    model ``T_k T_{k-1}^-1 T_k`` (whose :func:`inverse` assumes ``R^-1 = R^T``) amplifies that drift
    geometrically from frame to frame; re-projecting keeps every stored pose rigid.
    """
    R, t = T[..., :3, :3], T[..., :3, 3]
    U, _, Vh = torch.linalg.svd(R)
    d = torch.det(U @ Vh)
    S = torch.ones(R.shape[:-1], dtype=R.dtype, device=R.device)
    S[..., 2] = d
    return make_pose((U * S[..., None, :]) @ Vh, t)


def extrapolate_constant_velocity(prev: Tensor, last: Tensor) -> Tensor:
    """Constant-velocity prediction ``last @ prev^-1 @ last`` (``[..., 4, 4]``), re-projected onto SE(3).

    The same expression repeats the last relative motion for camera-to-world and for world-to-camera poses
    (inverting all three gives the other convention's formula), so both front end and SLAM loop use it.
    """
    return orthonormalize(last @ inverse(prev) @ last)


def retract_left(T: Tensor, xi: Tensor) -> Tensor:
    """The project's perturbation: ``exp(xi) @ T``."""
    return se3_exp(xi) @ T


# ----------------------------------------------------------------------------- quaternions
def quat_to_rotmat(q: Tensor) -> Tensor:
    """``[..., 4]`` quaternion ``[qx, qy, qz, qw]`` (normalised here) -> ``[..., 3, 3]``."""
    q = q / q.norm(dim=-1, keepdim=True)
    x, y, z, w = q.unbind(-1)
    return torch.stack(
        [
            torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            torch.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            torch.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def rotmat_to_quat(R: Tensor) -> Tensor:
    """``[..., 3, 3]`` rotation -> ``[..., 4]`` quaternion ``[qx, qy, qz, qw]`` with ``qw >= 0``."""
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    # Shepperd's method: pick the largest of four candidates for stability.
    cands = torch.stack(
        [1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1
    )
    k = cands.argmax(-1)
    s = torch.sqrt(cands.clamp_min(1e-12)) * 2  # 4 * |component|
    qw_ = torch.stack(
        [
            s[..., 0] / 4,
            (R[..., 2, 1] - R[..., 1, 2]) / s[..., 1],
            (R[..., 0, 2] - R[..., 2, 0]) / s[..., 2],
            (R[..., 1, 0] - R[..., 0, 1]) / s[..., 3],
        ],
        -1,
    )
    qx_ = torch.stack(
        [
            (R[..., 2, 1] - R[..., 1, 2]) / s[..., 0],
            s[..., 1] / 4,
            (R[..., 0, 1] + R[..., 1, 0]) / s[..., 2],
            (R[..., 0, 2] + R[..., 2, 0]) / s[..., 3],
        ],
        -1,
    )
    qy_ = torch.stack(
        [
            (R[..., 0, 2] - R[..., 2, 0]) / s[..., 0],
            (R[..., 0, 1] + R[..., 1, 0]) / s[..., 1],
            s[..., 2] / 4,
            (R[..., 1, 2] + R[..., 2, 1]) / s[..., 3],
        ],
        -1,
    )
    qz_ = torch.stack(
        [
            (R[..., 1, 0] - R[..., 0, 1]) / s[..., 0],
            (R[..., 0, 2] + R[..., 2, 0]) / s[..., 1],
            (R[..., 1, 2] + R[..., 2, 1]) / s[..., 2],
            s[..., 3] / 4,
        ],
        -1,
    )
    idx = k[..., None]
    q = torch.stack(
        [qx_.gather(-1, idx)[..., 0], qy_.gather(-1, idx)[..., 0], qz_.gather(-1, idx)[..., 0], qw_.gather(-1, idx)[..., 0]],
        -1,
    )
    q = q / q.norm(dim=-1, keepdim=True)
    return torch.where(q[..., 3:4] < 0, -q, q)


def pose_from_tq(t: Tensor, q: Tensor) -> Tensor:
    """Translation ``[..., 3]`` and quaternion ``[..., 4]`` (xyzw) -> ``[..., 4, 4]``."""
    return make_pose(quat_to_rotmat(q), t)


def pose_to_tq(T: Tensor) -> tuple[Tensor, Tensor]:
    """``[..., 4, 4]`` -> (translation ``[..., 3]``, quaternion ``[..., 4]`` xyzw)."""
    return T[..., :3, 3], rotmat_to_quat(T[..., :3, :3])


def rotation_angle(R: Tensor) -> Tensor:
    """Angle (radians) of rotation matrices ``[..., 3, 3]``."""
    cos = ((R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1) / 2).clamp(-1.0, 1.0)
    return torch.acos(cos)
