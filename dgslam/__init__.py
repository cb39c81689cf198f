"""dgslam: robust RGB-D SLAM in dynamic scenes with 3D Gaussian splatting (after DG-SLAM, NeurIPS 2024).

Pipeline, one sub-package per stage:
data -> masks -> frontend -> gaussians/render -> tracking/mapping -> slam -> eval.
"""
__version__ = "0.1.0"
