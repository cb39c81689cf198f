"""What a render returns (:class:`RenderOutput`) and the expected-depth rule every backend shares.

Apart from :mod:`dgslam.render.render` so that the backends (:mod:`dgslam.render.gsplat_backend`) build their
result without importing the facade that calls them.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

Tensor = torch.Tensor

DEPTH_WEIGHT_MIN = 1e-6  # expected depth is 0 where the accumulated opacity is at or below this


@dataclass
class RenderOutput:
    """What :func:`dgslam.render.render.render` returns (H x W = the camera's image size, N = number of Gaussians).

    color:   ``[3, H, W]`` RGB, background composited behind the map.
    depth:   ``[H, W]`` expected depth (opacity-weighted mean camera z, metres), 0 where ``alpha <= 1e-6``.
    alpha:   ``[H, W]`` accumulated opacity ``1 - T_final``.
    radii:   ``[N]`` int32 pixel radius of each Gaussian's footprint, 0 = culled / not on screen.
    visible: ``[N]`` bool, ``radii > 0``.
    means2d: ``[N, 2]`` projected centres (pixels; ``[1, N, 2]`` from gsplat); when it requires grad its ``.grad``
             is retained after ``backward()``: read it with :meth:`means2d_grad` (screen-space gradient for
             densification).
    depth_sum: ``[H, W]`` un-normalised ``sum z alpha_i T_i`` (metres).
    backend: the backend that actually rendered (``torch``, ``cpu`` or ``gsplat``).
    """

    color: Tensor
    depth: Tensor
    alpha: Tensor
    radii: Tensor
    visible: Tensor
    means2d: Tensor | None
    depth_sum: Tensor
    backend: str

    def means2d_grad(self) -> Tensor | None:
        """``[N, 2]`` gradient of the loss w.r.t. the projected centres after ``backward()`` (None before)."""
        if self.means2d is None or self.means2d.grad is None:
            return None
        return self.means2d.grad.reshape(-1, 2)


def expected_depth(depth_sum: Tensor, alpha: Tensor) -> Tensor:
    """``depth_sum / alpha`` where ``alpha > 1e-6``, else 0 (differentiable, no NaN gradients)."""
    ok = alpha > DEPTH_WEIGHT_MIN
    safe = torch.where(ok, alpha, torch.ones_like(alpha))
    return torch.where(ok, depth_sum / safe, torch.zeros_like(depth_sum))
