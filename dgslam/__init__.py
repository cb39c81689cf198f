"""dgslam: robust RGB-D SLAM in dynamic scenes with 3D Gaussian splatting (after DG-SLAM, NeurIPS 2024).

Pipeline, one sub-package per stage:
data -> masks -> frontend -> gaussians/render -> tracking/mapping -> slam -> eval.
Imports go down the layers of tests/test_layers.py (LAYERS, with the reasons): utils, geometry, config < data <
masks < frontend < gaussians < render < mapping < tracking < eval < slam < sweep, train, viz < cli.
"""
__version__ = "0.1.0"

# libgomp reads OMP_WAIT_POLICY once, when torch's OpenMP runtime loads. Its default spins after every parallel
# region; on small shared CPU machines that costs a scheduler slice per region (measured 3-10x slower renders and
# BA under load, BENCHMARKS.md "Renderer"). Passive waiting is the default here unless the user set the variable;
# it only takes effect when dgslam is imported before torch, as every script in scripts/ does.
import os as _os

_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
del _os
