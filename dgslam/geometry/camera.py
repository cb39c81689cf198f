"""Pinhole camera: intrinsics, projection and back-projection (OpenCV axes: x right, y down, z forward)."""
from __future__ import annotations

from dataclasses import dataclass, replace

import torch

Tensor = torch.Tensor


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels for an image of ``width x height`` pixels.

    Pixel centres are at integer coordinates: pixel (u, v) covers [u-0.5, u+0.5).
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def K(self, dtype=torch.float32, device=None) -> Tensor:
        """``[3, 3]`` calibration matrix."""
        return torch.tensor(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=dtype, device=device
        )

    def scaled(self, width: int, height: int) -> "Intrinsics":
        """Intrinsics of the same camera resized to ``width x height`` (pixel-centre convention)."""
        sx, sy = width / self.width, height / self.height
        return Intrinsics(
            fx=self.fx * sx,
            fy=self.fy * sy,
            cx=(self.cx + 0.5) * sx - 0.5,
            cy=(self.cy + 0.5) * sy - 0.5,
            width=width,
            height=height,
        )

    def cropped(self, border: int) -> "Intrinsics":
        """Intrinsics after cutting ``border`` pixels from every side."""
        if border <= 0:
            return self
        return replace(
            self, cx=self.cx - border, cy=self.cy - border, width=self.width - 2 * border, height=self.height - 2 * border
        )

    def as_tuple(self) -> tuple[float, float, float, float]:
        return (self.fx, self.fy, self.cx, self.cy)


def pixel_grid(height: int, width: int, dtype=torch.float32, device=None) -> tuple[Tensor, Tensor]:
    """``(u, v)`` pixel coordinates, each ``[H, W]``."""
    v, u = torch.meshgrid(
        torch.arange(height, dtype=dtype, device=device), torch.arange(width, dtype=dtype, device=device), indexing="ij"
    )
    return u, v


def backproject(depth: Tensor, intr: Intrinsics) -> Tensor:
    """Depth ``[..., H, W]`` (metres, camera z) -> camera points ``[..., H, W, 3]``."""
    H, W = depth.shape[-2:]
    u, v = pixel_grid(H, W, depth.dtype, depth.device)
    x = (u - intr.cx) / intr.fx * depth
    y = (v - intr.cy) / intr.fy * depth
    return torch.stack([x, y, depth], -1)


def project(points: Tensor, intr: Intrinsics, eps: float = 1e-6) -> tuple[Tensor, Tensor]:
    """Camera points ``[..., 3]`` -> (pixels ``[..., 2]`` as (u, v), depth z ``[...]``)."""
    z = points[..., 2]
    zs = torch.where(z.abs() < eps, torch.full_like(z, eps), z)
    u = intr.fx * points[..., 0] / zs + intr.cx
    v = intr.fy * points[..., 1] / zs + intr.cy
    return torch.stack([u, v], -1), z


def project_jacobian(points: Tensor, intr: Intrinsics) -> Tensor:
    """d(u, v)/d(x, y, z) of :func:`project`: ``[..., 3] -> [..., 2, 3]``."""
    x, y, z = points.unbind(-1)
    iz = 1.0 / z
    zero = torch.zeros_like(z)
    row_u = torch.stack([intr.fx * iz, zero, -intr.fx * x * iz * iz], -1)
    row_v = torch.stack([zero, intr.fy * iz, -intr.fy * y * iz * iz], -1)
    return torch.stack([row_u, row_v], -2)
