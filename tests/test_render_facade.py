"""The render() facade: config keys, backend choice, culling, overrides, gradients plumbing, gsplat (GPU only)."""
from __future__ import annotations

import math

import pytest
import torch

from dgslam.gaussians import GaussianMap
from dgslam.geometry import se3
from dgslam.geometry.camera import Intrinsics
from dgslam.render import render, render_from_config, render_tensors, resolve_backend
from dgslam.render.config import RenderConfig
from dgslam.render.gsplat_backend import gsplat_available
from oracle_render import oracle_render
from render_scenes import random_scene

torch.set_num_threads(2)
CAM = Intrinsics(fx=40.0, fy=42.0, cx=19.5, cy=14.0, width=40, height=30)


def _map(n=60, seed=0) -> GaussianMap:
    scene, _, _, _ = random_scene(n, CAM.width, CAM.height, seed, dtype=torch.float32, kinds="plain")
    g = GaussianMap(
        scene["means"], scene["scales"].log(), scene["quats"], torch.logit(scene["opacities"]),
        scene["sh"][:, :1], scene["sh"][:, 1:],
    )
    return g


def _pose(seed=0):
    _, _, T_cw, _ = random_scene(60, CAM.width, CAM.height, seed, dtype=torch.float32, kinds="plain")
    return T_cw


def test_render_from_config_reads_every_key():
    gm, T = _map(), _pose()
    cfg = RenderConfig(backend="torch", near=0.01, sh_degree=1, background=[0.2, 0.4, 0.6])
    out = render_from_config(gm, CAM, T, cfg)
    assert out.backend == "torch"
    ref = render(gm, CAM, T, background=torch.tensor([0.2, 0.4, 0.6]), backend="torch", sh_degree=1)
    assert torch.equal(out.color, ref.color)
    assert not torch.allclose(out.color, render(gm, CAM, T, background=torch.tensor([0.2, 0.4, 0.6]), backend="torch").color)
    # near: with a far near plane everything is culled and the image is the background.
    far = render_from_config(gm, CAM, T, RenderConfig(backend="torch", near=100.0, background=[0.2, 0.4, 0.6]))
    assert not far.visible.any()
    assert torch.allclose(far.color, torch.tensor([0.2, 0.4, 0.6])[:, None, None].expand(3, 30, 40))
    with pytest.raises(ValueError, match="render.background"):
        render_from_config(gm, CAM, T, RenderConfig(background=[0.0, 1.0]))


def test_backend_resolution():
    cpu = torch.device("cpu")
    assert resolve_backend("torch", cpu) == "torch"
    assert resolve_backend("auto", cpu) in ("cpu", "torch")
    with pytest.raises(ValueError, match="render.backend"):
        resolve_backend("vulkan", cpu)
    with pytest.raises(RuntimeError, match="gsplat"):
        resolve_backend("gsplat", cpu)


def test_near_plane_culls_exactly():
    """One Gaussian straddling the near plane: visible iff its centre z > near."""
    gm = GaussianMap.from_points(torch.tensor([[0.0, 0.0, 0.5]]), torch.tensor([[1.0, 0.0, 0.0]]), scale=0.01, opacity=0.9)
    eye = torch.eye(4)
    assert render(gm, CAM, eye, backend="torch", near=0.49).visible.all()
    assert not render(gm, CAM, eye, backend="torch", near=0.5).visible.any()


def test_empty_map_and_colors_override():
    empty = GaussianMap.empty()
    out = render(empty, CAM, torch.eye(4), background=torch.tensor([0.1, 0.2, 0.3]), backend="torch")
    assert out.color.shape == (3, 30, 40) and torch.allclose(out.color[:, 5, 7], torch.tensor([0.1, 0.2, 0.3]))
    assert (out.alpha == 0).all() and out.radii.shape == (0,)
    gm, T = _map(), _pose()
    cols = torch.rand(len(gm), 3)
    o = render(gm, CAM, T, backend="torch", colors=cols)
    c0, _, a0 = oracle_render(
        gm.means, gm.rotations, gm.scales, gm.opacities, gm.sh, CAM.fx, CAM.fy, CAM.cx, CAM.cy, 40, 30, T,
        torch.zeros(3), colors=cols,
    )
    assert (o.color.double() - c0).abs().max() < 1e-4 and (o.alpha.double() - a0).abs().max() < 1e-4


def test_gradient_plumbing_detach_and_means2d():
    gm, T = _map(), _pose()
    xi = torch.zeros(6, requires_grad=True)
    out = render(gm, CAM, se3.se3_exp(xi) @ T, backend="torch", detach_gaussians=True)
    out.color.sum().backward()
    assert xi.grad is not None and xi.grad.abs().sum() > 0
    assert all(p.grad is None for p in gm.parameters())
    out = render(gm, CAM, T, backend="torch")
    (out.color.sum() + out.depth.sum()).backward()
    for name, p in gm.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, name
    g2 = out.means2d_grad()
    assert g2.shape == (len(gm), 2)
    assert (g2[~out.visible] == 0).all() and g2[out.visible].abs().sum() > 0


def test_left_twist_matches_finite_difference():
    """d loss / d xi for T = exp(xi) @ T0 (the documented convention) against central differences in float64."""
    scene, cam, T_cw, bg = random_scene(30, 24, 18, 7, kinds="plain")
    wc = torch.rand(3, 18, 24, dtype=torch.float64, generator=torch.Generator().manual_seed(1))

    def loss(xi):
        out = render_tensors(**scene, camera=cam, world_to_camera=se3.se3_exp(xi) @ T_cw, background=bg, backend="torch")
        return (out.color * wc).sum() + out.depth.sum()

    xi = torch.zeros(6, dtype=torch.float64, requires_grad=True)
    loss(xi).backward()
    eps = 1e-6
    fd = torch.stack([(loss(eps * e) - loss(-eps * e)) / (2 * eps) for e in torch.eye(6, dtype=torch.float64)])
    assert torch.allclose(xi.grad, fd, rtol=1e-4, atol=1e-6)


@pytest.mark.gpu
@pytest.mark.skipif(not (torch.cuda.is_available() and gsplat_available()), reason="needs CUDA and gsplat")
def test_gsplat_matches_torch_backend():
    dev = torch.device("cuda")
    scene, cam, T_cw, bg = random_scene(200, 64, 48, 3, dtype=torch.float32, kinds="plain")
    s = {k: v.to(dev) for k, v in scene.items()}
    a = render_tensors(**s, camera=cam, world_to_camera=T_cw.to(dev), background=bg.to(dev), backend="gsplat")
    b = render_tensors(**s, camera=cam, world_to_camera=T_cw.to(dev), background=bg.to(dev), backend="torch")
    assert a.backend == "gsplat"
    assert (a.color - b.color).abs().max() < 2e-2
    assert (a.alpha - b.alpha).abs().max() < 2e-2
    solid = b.alpha > 0.5
    assert (a.depth - b.depth)[solid].abs().max() < 2e-2 * math.ceil(float(b.depth.max()))


def _fake_gsplat_rasterization(means, quats, scales, opacities, colors, viewmats, Ks, width, height, near_plane=0.01,
                               eps2d=0.3, sh_degree=None, packed=True, render_mode="RGB", rasterize_mode="classic",
                               **unused):
    """A CPU stand-in written to gsplat's documented contract: wxyz quaternions, pixel (i, j) sampled at
    (i + 0.5, j + 0.5), SH colours when ``sh_degree`` is set, ``RGB+ED`` = RGB and alpha-normalised depth."""
    assert render_mode == "RGB+ED" and eps2d == 0.3 and rasterize_mode == "classic" and not packed
    K = Ks[0]
    cam = Intrinsics(fx=float(K[0, 0]), fy=float(K[1, 1]), cx=float(K[0, 2]) - 0.5, cy=float(K[1, 2]) - 0.5,
                     width=width, height=height)
    q_xyzw = torch.cat([quats[:, 1:], quats[:, :1]], -1)
    kw = dict(sh=colors, sh_degree=sh_degree) if sh_degree is not None else dict(sh=None, colors=colors)
    out = render_tensors(means, q_xyzw, scales, opacities, camera=cam, world_to_camera=viewmats[0],
                         background=torch.zeros(3, dtype=means.dtype), backend="torch", near=near_plane, **kw)
    ed = out.depth_sum / out.alpha.clamp_min(1e-10)
    render_colors = torch.cat([out.color, ed[None]], 0).permute(1, 2, 0)[None]
    return render_colors, out.alpha[None, :, :, None], {"radii": out.radii[None], "means2d": out.means2d[None]}


def test_gsplat_bridge_conventions_with_a_fake_gsplat(monkeypatch):
    """render_gsplat's conversions (quaternion order, +0.5 pixel centres, ED -> depth, background) on CPU."""
    import sys
    import types

    from dgslam.render.gsplat_backend import render_gsplat

    monkeypatch.setitem(sys.modules, "gsplat", types.SimpleNamespace(rasterization=_fake_gsplat_rasterization))
    scene, cam, T_cw, bg = random_scene(80, 36, 28, 9, dtype=torch.float32)
    a = render_gsplat(**scene, camera=cam, world_to_camera=T_cw, background=bg, near=0.01, sh_degree=3)
    b = render_tensors(**scene, camera=cam, world_to_camera=T_cw, background=bg, backend="torch")
    assert a.backend == "gsplat"
    assert torch.allclose(a.color, b.color, atol=1e-5) and torch.allclose(a.alpha, b.alpha, atol=1e-6)
    assert torch.allclose(a.depth, b.depth, atol=1e-4) and torch.equal(a.radii, b.radii)
    cols = torch.rand(80, 3)
    a = render_gsplat(**scene, camera=cam, world_to_camera=T_cw, background=bg, near=0.01, sh_degree=3, colors=cols)
    b = render_tensors(**scene, camera=cam, world_to_camera=T_cw, background=bg, backend="torch", colors=cols)
    assert torch.allclose(a.color, b.color, atol=1e-5)


def test_bad_settings_name_the_config_key():
    gm, T = _map(), _pose()
    with pytest.raises(ValueError, match="render.sh_degree"):
        render(gm, CAM, T, backend="torch", sh_degree=4)
    with pytest.raises(ValueError, match="render.near"):
        render(gm, CAM, T, backend="torch", near=0.0)
    with pytest.raises(ValueError, match="4, 4"):
        render(gm, CAM, T[:3], backend="torch")
