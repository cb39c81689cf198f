"""The 3D Gaussian map: parameters, activations, Adam state surgery, PLY / torch I/O, spherical harmonics."""
from dgslam.gaussians.map import PARAM_NAMES, GaussianMap, init_params
from dgslam.gaussians.sh import eval_sh, num_sh_coeffs, rgb_to_sh_dc, sh_dc_to_rgb, sh_to_color

__all__ = ["GaussianMap", "PARAM_NAMES", "init_params", "eval_sh", "sh_to_color", "num_sh_coeffs", "rgb_to_sh_dc", "sh_dc_to_rgb"]
