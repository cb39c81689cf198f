"""Geometry: the project's single SE(3) convention (see :mod:`dgslam.geometry.se3`) and the pinhole camera."""
from dgslam.geometry.camera import Intrinsics, backproject, pixel_grid, project, project_jacobian  # noqa: F401
from dgslam.geometry import se3  # noqa: F401
