"""3D Gaussians + world-to-camera pose -> per-Gaussian 2D parameters (EWA splatting), pure torch with autograd.

The math is the shared render spec (the rasterizer, :mod:`dgslam.render.rasterize`, does the 2D half):

* camera point ``p = R_cw x_w + t_cw``; Gaussians with ``z <= near`` are culled;
* mean ``u = fx x/z + cx``, ``v = fy y/z + cy`` (pixel centres at integer coordinates);
* ``Sigma_2d = J R_cw Sigma_w R_cw^T J^T + 0.3 I`` with ``Sigma_w = R S S^T R^T`` and the EWA Jacobian ``J`` evaluated
  at ``x/z, y/z`` clamped to ``+-1.3 tan(half fov)`` (``tan_x = W / (2 fx)``), as in 3DGS;
* conic ``(a, b, c)`` = the inverse of ``Sigma_2d``; culled when ``det(Sigma_2d) <= 0``;
* opacity-aware radius ``ceil(sqrt(2 ln(255 o) lambda_max))`` pixels (culled when ``255 o <= 1``), 0 when the
  square of that half-size around the mean misses every pixel centre of the image.

Everything is vectorised over Gaussians (no Python loops); culled Gaussians get finite dummy values and radius 0,
and no gradient flows into them.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from dgslam.geometry.camera import Intrinsics
from dgslam.geometry.se3 import quat_to_rotmat

Tensor = torch.Tensor

LOWPASS = 0.3  # pixels^2 added to the 2D covariance (anti-aliasing low-pass, 3DGS)
FOV_CLAMP = 1.3  # x/z, y/z clamped to this many times tan(half fov) in the EWA Jacobian
ALPHA_MIN = 1.0 / 255.0  # the rasterizer's alpha cut-off; sets the opacity-aware radius


@dataclass
class Projection:
    """Per-Gaussian 2D parameters (``N`` = number of Gaussians, culled ones included with radius 0).

    means2d: ``[N, 2]`` pixel coordinates (u, v).
    conics:  ``[N, 3]`` inverse 2D covariance ``(a, b, c)``, 1/pixels^2.
    depths:  ``[N]`` camera z, metres.
    radii:   ``[N]`` int32 radius of the touched square in pixels; 0 = culled.
    cov2d:   ``[N, 3]`` 2D covariance ``(s_uu, s_uv, s_vv)`` with the low-pass term, pixels^2.
    means_cam: ``[N, 3]`` camera-frame centres, metres.
    """

    means2d: Tensor
    conics: Tensor
    depths: Tensor
    radii: Tensor
    cov2d: Tensor
    means_cam: Tensor

    @property
    def visible(self) -> Tensor:
        """``[N]`` bool: not culled."""
        return self.radii > 0


def covariance_factor(quats: Tensor, scales: Tensor) -> Tensor:
    """``M = R(q) diag(s)`` ``[N, 3, 3]`` so that ``Sigma_w = M M^T``; ``quats [N, 4]`` xyzw, ``scales [N, 3]`` metres."""
    return quat_to_rotmat(quats) * scales[:, None, :]


def project_gaussians(
    means: Tensor,
    quats: Tensor,
    scales: Tensor,
    opacities: Tensor,
    world_to_camera: Tensor,
    camera: Intrinsics,
    near: float = 0.01,
) -> Projection:
    """Project 3D Gaussians into the image of ``camera`` at pose ``world_to_camera``.

    Args:
        means: ``[N, 3]`` world centres (metres).
        quats: ``[N, 4]`` rotations ``[qx, qy, qz, qw]`` (normalised here).
        scales: ``[N, 3]`` standard deviations (metres, already activated).
        opacities: ``[N]`` in (0, 1) (already activated; only used for the radius / culling).
        world_to_camera: ``[4, 4]`` T_cw (may require grad).
        camera: pinhole intrinsics and image size.
        near: metres; Gaussians with camera z <= near are culled.

    Returns:
        :class:`Projection`, differentiable w.r.t. means, quats, scales and world_to_camera.
    """
    dtype = means.dtype
    R_cw = world_to_camera[:3, :3].to(dtype)
    t_cw = world_to_camera[:3, 3].to(dtype)
    p = means @ R_cw.T + t_cw  # [N, 3]
    x, y, z = p.unbind(-1)
    in_front = z > near
    zs = torch.where(in_front, z, torch.ones_like(z))  # keeps culled rows finite (and gradient-free)
    inv_z = 1.0 / zs
    fx, fy, cx, cy = camera.fx, camera.fy, camera.cx, camera.cy
    W, H = camera.width, camera.height
    u = fx * x * inv_z + cx
    v = fy * y * inv_z + cy

    # EWA Jacobian at the clamped normalised coordinates; T = J R_cw M  [N, 2, 3], Sigma_2d = T T^T + 0.3 I.
    lim_x = FOV_CLAMP * 0.5 * W / fx
    lim_y = FOV_CLAMP * 0.5 * H / fy
    xn = (x * inv_z).clamp(-lim_x, lim_x)
    yn = (y * inv_z).clamp(-lim_y, lim_y)
    A = torch.einsum("ij,njk->nik", R_cw, covariance_factor(quats, scales))  # [N, 3, 3] = R_cw R S
    a_x, a_y, a_z = A[:, 0, :], A[:, 1, :], A[:, 2, :]
    t0 = (fx * inv_z)[:, None] * (a_x - xn[:, None] * a_z)  # row 0 of J A
    t1 = (fy * inv_z)[:, None] * (a_y - yn[:, None] * a_z)  # row 1 of J A
    s_uu = (t0 * t0).sum(-1) + LOWPASS
    s_uv = (t0 * t1).sum(-1)
    s_vv = (t1 * t1).sum(-1) + LOWPASS
    det = s_uu * s_vv - s_uv * s_uv
    ok = in_front & (det > 0)
    det_s = torch.where(ok, det, torch.ones_like(det))
    conics = torch.stack([s_vv / det_s, -s_uv / det_s, s_uu / det_s], -1)

    with torch.no_grad():
        half_tr = 0.5 * (s_uu + s_vv)
        lam_max = half_tr + torch.sqrt((0.25 * (s_uu - s_vv) ** 2 + s_uv * s_uv).clamp_min(0.0))
        o = opacities.detach()
        ok = ok & (o > ALPHA_MIN)
        log_term = torch.log((o / ALPHA_MIN).clamp_min(1.0))  # ln(255 o)
        r = torch.ceil(torch.sqrt(2.0 * log_term * lam_max.clamp_min(0.0)))
        ud, vd = u.detach(), v.detach()
        on_image = (ud + r >= 0) & (ud - r <= W - 1) & (vd + r >= 0) & (vd - r <= H - 1)
        ok = ok & on_image & torch.isfinite(r) & (r > 0)
        radii = torch.where(ok, r, torch.zeros_like(r)).to(torch.int32)

    zero2 = torch.zeros_like(means[:, :2])
    okc = ok[:, None]
    means2d = torch.where(okc, torch.stack([u, v], -1), zero2)
    conics = torch.where(okc, conics, torch.zeros_like(conics))
    depths = torch.where(ok, z, torch.zeros_like(z))
    cov2d = torch.stack([s_uu, s_uv, s_vv], -1)
    return Projection(means2d=means2d, conics=conics, depths=depths, radii=radii, cov2d=cov2d, means_cam=p)


def camera_center(world_to_camera: Tensor) -> Tensor:
    """Camera centre in world coordinates ``-R_cw^T t_cw`` ``[3]`` (differentiable)."""
    R = world_to_camera[:3, :3]
    return -(R.transpose(0, 1) @ world_to_camera[:3, 3])


__all__ = ["Projection", "project_gaussians", "covariance_factor", "camera_center", "LOWPASS", "FOV_CLAMP"]
