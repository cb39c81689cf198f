"""Differentiable Gaussian rendering: ``render(gaussians, camera, world_to_camera) -> RenderOutput``.

Backends behind the one call (config key ``render.backend``): ``torch`` (reference), ``cpu`` (C++ kernel),
``gsplat`` (CUDA), ``auto``. See :mod:`dgslam.render.render` for the pose-gradient convention.
"""
from dgslam.render.output import RenderOutput, expected_depth
from dgslam.render.projection import Projection, project_gaussians
from dgslam.render.render import BACKENDS, render, render_from_config, render_tensors, resolve_backend

__all__ = [
    "render",
    "render_from_config",
    "render_tensors",
    "RenderOutput",
    "resolve_backend",
    "expected_depth",
    "project_gaussians",
    "Projection",
    "BACKENDS",
]
