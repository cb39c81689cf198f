"""Every available render backend against the dense float64 brute-force oracle (tests/oracle_render.py)."""
from __future__ import annotations

import functools

import pytest
import torch

from dgslam.geometry import se3
from dgslam.geometry.camera import Intrinsics
from dgslam.render import render_tensors
from oracle_render import oracle_render
from render_scenes import random_scene

torch.set_num_threads(2)


def _cpu_backends() -> list[str]:
    out = ["torch"]
    try:
        from dgslam.render.cpu_kernel import cpu_kernel_available

        if cpu_kernel_available():
            out.append("cpu")
    except ImportError:
        pass
    return out


BACKENDS = _cpu_backends()
SHAPES = [  # (N, width, height, seed)
    (1, 16, 16, 0),
    (7, 23, 17, 1),
    (40, 40, 30, 2),
    (120, 33, 47, 3),
    (300, 64, 48, 4),
]


def _run(scene, cam, T_cw, bg, backend, dtype, sh_degree=3):
    s = {k: v.to(dtype).clone().requires_grad_(True) for k, v in scene.items()}
    xi = torch.zeros(6, dtype=dtype, requires_grad=True)
    T = se3.se3_exp(xi) @ T_cw.to(dtype)
    if backend == "oracle":
        c, d, a = oracle_render(
            s["means"], s["quats"], s["scales"], s["opacities"], s["sh"], cam.fx, cam.fy, cam.cx, cam.cy,
            cam.width, cam.height, T, bg, sh_degree=sh_degree,
        )
    else:
        out = render_tensors(
            s["means"], s["quats"], s["scales"], s["opacities"], s["sh"], cam, T, bg.to(dtype), backend=backend,
            sh_degree=sh_degree,
        )
        c, d, a = out.color, out.depth, out.alpha
    return s, xi, (c, d, a)


def _loss(c, d, a, seed):
    g = torch.Generator().manual_seed(seed + 100)
    wc = torch.rand(c.shape, generator=g, dtype=torch.float64).to(c.dtype)
    wd = torch.rand(d.shape, generator=g, dtype=torch.float64).to(c.dtype)
    wa = torch.rand(a.shape, generator=g, dtype=torch.float64).to(c.dtype)
    return (c * wc).sum() + 0.3 * (d * wd).sum() + (a * wa).sum()


def _grads(s, xi):
    return {**{k: v.grad.detach().double() for k, v in s.items()}, "pose": xi.grad.detach().double()}


@functools.lru_cache(maxsize=None)
def _oracle(n, width, height, seed):
    """Oracle outputs and gradients for one scene (computed once, shared by every backend / dtype)."""
    scene, cam, T_cw, bg = random_scene(n, width, height, seed)
    s_ref, xi_ref, (c0, d0, a0) = _run(scene, cam, T_cw, bg, "oracle", torch.float64)
    _loss(c0, d0, a0, seed).backward()
    return (c0.detach(), d0.detach(), a0.detach()), _grads(s_ref, xi_ref)


def _rel(a, b):
    return float((a - b).norm() / b.norm().clamp_min(1e-12))


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("n,width,height,seed", SHAPES)
def test_backend_matches_oracle(backend, dtype, n, width, height, seed):
    if backend == "cpu" and dtype == torch.float64:
        pytest.skip("the cpu kernel is float32 only")
    scene, cam, T_cw, bg = random_scene(n, width, height, seed)
    (c0, d0, a0), g_ref = _oracle(n, width, height, seed)
    s, xi, (c, d, a) = _run(scene, cam, T_cw, bg, backend, dtype)
    assert c.shape == (3, height, width) and d.shape == (height, width) and a.shape == (height, width)
    assert torch.isfinite(c).all() and torch.isfinite(d).all() and torch.isfinite(a).all()
    assert (a0 > 0.01).any(), "degenerate scene: nothing visible"
    assert (c.double() - c0).abs().max() < 1e-4
    assert (a.double() - a0).abs().max() < 1e-4
    # Expected depth divides by alpha: compare where the weight is not tiny (absolute 1e-4 in metres otherwise).
    solid = a0 > 1e-2
    assert (d.double() - d0)[solid].abs().max() < 1e-4 * max(1.0, float(d0.max()))
    _loss(c, d, a, seed).backward()
    g = _grads(s, xi)
    for k in g_ref:
        if g_ref[k].norm() == 0:
            assert g[k].norm() == 0, k
            continue
        assert _rel(g[k], g_ref[k]) < 1e-3, (k, _rel(g[k], g_ref[k]))


@pytest.mark.parametrize("sh_degree", [0, 1, 2])
def test_lower_sh_degrees_match_oracle(sh_degree):
    scene, cam, T_cw, bg = random_scene(60, 32, 24, 11 + sh_degree, sh_scale=0.5)
    _, _, (c0, d0, a0) = _run(scene, cam, T_cw, bg, "oracle", torch.float64, sh_degree)
    _, _, (c, d, a) = _run(scene, cam, T_cw, bg, "torch", torch.float64, sh_degree)
    assert (c - c0).abs().max() < 1e-9 and (a - a0).abs().max() < 1e-9


def test_all_behind_camera_gives_background():
    scene, cam, T_cw, bg = random_scene(30, 20, 10, 3, kinds="plain")
    flip = torch.diag(torch.tensor([1.0, -1.0, -1.0, 1.0], dtype=torch.float64))  # rotate 180 deg about x
    out = render_tensors(**scene, camera=cam, world_to_camera=flip @ T_cw, background=bg, backend="torch")
    assert not out.visible.any()
    assert torch.allclose(out.color, bg[:, None, None].expand(3, 10, 20))
    assert (out.alpha == 0).all() and (out.depth == 0).all()


def test_gradcheck_tiny_scene_torch_backend():
    """torch.autograd.gradcheck of the full facade (projection + SH + rasterizer) in float64."""
    d = torch.float64
    cam = Intrinsics(fx=8.0, fy=7.5, cx=4.2, cy=2.9, width=9, height=7)
    T_cw = se3.se3_exp(torch.tensor([0.05, -0.02, 0.1, 0.03, -0.05, 0.02], dtype=d))
    # Two overlapping anisotropic Gaussians in view, clear of the non-smooth spots (alpha clamp at 0.99, 1/255 cut).
    g = torch.Generator().manual_seed(0)
    scene = dict(
        means=se3.transform_points(se3.inverse(T_cw), torch.tensor([[0.2, 0.1, 2.0], [-0.3, -0.1, 2.6]], dtype=d)),
        quats=torch.nn.functional.normalize(torch.randn(2, 4, generator=g, dtype=d), dim=-1),
        scales=torch.tensor([[0.9, 0.5, 0.6], [0.7, 1.0, 0.3]], dtype=d),
        opacities=torch.tensor([0.5, 0.6], dtype=d),
        sh=torch.randn(2, 4, 3, generator=g, dtype=d) * 0.3,  # degree 1 keeps the number of inputs small
    )
    bg = torch.tensor([0.1, 0.5, 0.9], dtype=d)
    out = render_tensors(**scene, camera=cam, world_to_camera=T_cw, background=bg, backend="torch", sh_degree=1)
    assert out.visible.all() and (out.alpha > 0.3).float().mean() > 0.5  # both on screen, overlapping
    names = ["means", "quats", "scales", "opacities", "sh"]
    inputs = [scene[k].clone().requires_grad_(True) for k in names] + [torch.zeros(6, dtype=torch.float64, requires_grad=True)]

    def f(means, quats, scales, opacities, sh, xi):
        out = render_tensors(
            means, quats, scales, opacities, sh, cam, se3.se3_exp(xi) @ T_cw, bg, backend="torch", sh_degree=1
        )
        flat = torch.cat([out.color.reshape(-1), out.depth.reshape(-1), out.alpha.reshape(-1)])
        return flat @ proj  # 6 random combinations of all outputs: few backward passes, every pixel involved

    proj = torch.randn(5 * 9 * 7, 6, dtype=torch.float64, generator=torch.Generator().manual_seed(0))

    assert torch.autograd.gradcheck(f, inputs, eps=1e-6, atol=1e-5, rtol=1e-4)
