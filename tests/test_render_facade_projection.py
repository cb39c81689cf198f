"""gradcheck of the EWA projection alone (cheap, so on a mixed scene: behind, off-screen, clamped, tiny, faint)."""
from __future__ import annotations

import torch

from dgslam.render.projection import project_gaussians
from render_scenes import random_scene

torch.set_num_threads(2)


def test_projection_gradcheck():
    scene, cam, T_cw, _ = random_scene(24, 20, 16, 5)  # mixed: behind, off-screen, clamped, tiny, faint

    def f(means, quats, scales, T):
        pr = project_gaussians(means, quats, scales, scene["opacities"], T, cam, 0.01)
        return pr.means2d, pr.conics, pr.depths

    inputs = [scene[k].clone().requires_grad_(True) for k in ("means", "quats", "scales")]
    inputs.append(T_cw.clone().requires_grad_(True))
    assert torch.autograd.gradcheck(f, inputs, eps=1e-6, atol=1e-6, rtol=1e-5)
