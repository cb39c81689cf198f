"""Second-order fine tracking: the analytic render Jacobian against finite differences of the real render, the
Levenberg-Marquardt solver recovering a pose, and the affine exposure model recovering a known gain and bias."""
from __future__ import annotations

import math

import pytest
import torch

from dgslam.geometry.camera import Intrinsics
from dgslam.geometry.se3 import inverse, rotation_angle, se3_exp
from dgslam.render import render_from_config
from dgslam.render.config import RenderConfig
from dgslam.tracking.config import TrackingConfig
from dgslam.tracking.fine import FineTracker
from dgslam.tracking.gauss_newton import Residuals, normal_equations, weighted_l1
from dgslam.tracking.jacobian import render_pose_jacobian
from render_scenes import textured_wall_scene

INTR = Intrinsics(60.0, 60.0, 31.5, 23.5, 64, 48)
RCFG = RenderConfig(sh_degree=0)


@pytest.fixture(scope="module")
def scene():
    gmap = textured_wall_scene()
    with torch.no_grad():
        out = render_from_config(gmap, INTR, torch.eye(4), RCFG)
    return gmap, out


@pytest.fixture(scope="module")
def smooth_scene():
    # lower texture frequencies (wavelengths >= 19 px: the central difference is exact to 2 %) and 2 cm of depth
    # jitter (the splats' order stays put under the probe motions)
    gmap = textured_wall_scene(texture_scale=0.4, jitter=0.02)
    with torch.no_grad():
        out = render_from_config(gmap, INTR, torch.eye(4), RCFG)
    return gmap, out


def _render(gmap, xi):
    with torch.no_grad():
        return render_from_config(gmap, INTR, se3_exp(xi.float()) @ torch.eye(4), RCFG)


@pytest.mark.parametrize("axis", range(6))
def test_pose_jacobian_matches_finite_differences_of_the_render(smooth_scene, axis):
    """Each column of the analytic Jacobian against a central difference of two real renders, on the pixels the
    Jacobian calls valid (away from the box's occlusion edge). The render itself is not exactly smooth (splat cut-offs,
    early termination): its own autograd derivative differs from the finite difference by 10-20 %, hence the
    tolerances; a sign or term error gives a relative error near or above 1."""
    gmap, out = smooth_scene
    jac = render_pose_jacobian(out.color, out.depth, out.alpha, INTR, alpha_min=0.5, edge_ratio=0.05)
    h = 4e-3
    e = torch.zeros(6, dtype=torch.float64)
    e[axis] = h
    plus, minus = _render(gmap, e), _render(gmap, -e)
    fd_c = (plus.color - minus.color) / (2 * h)
    fd_d = (plus.depth - minus.depth) / (2 * h)
    v = jac.valid.clone()
    v[:3], v[-3:], v[:, :3], v[:, -3:] = False, False, False, False
    assert int(v.sum()) > 0.5 * v.numel()
    an_c, an_d = jac.color[..., axis][:, v], jac.depth[..., axis][v]
    num_c, num_d = fd_c[:, v], fd_d[v]
    assert float((an_c - num_c).norm() / num_c.norm()) < 0.25
    corr = torch.corrcoef(torch.stack([an_c.reshape(-1), num_c.reshape(-1)]))[0, 1]
    assert float(corr) > 0.95
    # depth: 5 % of the pixels (splats popping at the cut-off) dominate a plain norm; the rest within 25 %
    err = (an_d - num_d).abs().sort().values[: int(0.95 * num_d.numel())]
    assert float(err.norm() / num_d.norm()) < 0.25


def test_gauss_newton_recovers_a_perturbed_pose_in_few_renders(scene):
    gmap, out = scene
    gt = torch.eye(4, dtype=torch.float64)
    start = se3_exp(torch.tensor([0.01, -0.008, 0.006, 0.004, -0.005, 0.003], dtype=torch.float64)) @ gt
    cfg = TrackingConfig(solver="gauss_newton", gn_iters=10, exposure=False)
    res = FineTracker(cfg, RCFG, INTR, torch.device("cpu")).track(gmap, out.color, out.depth,
                                                                   torch.ones_like(out.depth, dtype=torch.bool), start)
    rel = inverse(res.pose_c2w) @ gt
    assert res.refined and res.solver == "gauss_newton"
    assert res.loss_best < 0.2 * res.loss_start
    assert float(rel[:3, 3].norm()) < 1e-3, rel
    assert float(rotation_angle(rel[:3, :3])) < 1e-3


def test_exposure_model_recovers_a_known_gain_and_bias(scene):
    """The frame is the map's render with a known affine brightness (gain 1.3, bias -0.05) at a shifted pose: the
    solver finds the pose and (a, b) = (log 1.3, -0.05)."""
    gmap, out = scene
    gain, bias = 1.3, -0.05
    rgb = out.color * gain + bias
    gt = torch.eye(4, dtype=torch.float64)
    start = se3_exp(torch.tensor([0.006, 0.004, -0.004, -0.003, 0.002, 0.002], dtype=torch.float64)) @ gt
    cfg = TrackingConfig(solver="gauss_newton", gn_iters=15, exposure=True, exposure_prior=1e-6)
    res = FineTracker(cfg, RCFG, INTR, torch.device("cpu")).track(gmap, rgb, out.depth,
                                                                   torch.ones_like(out.depth, dtype=torch.bool), start)
    a, b = res.exposure
    assert abs(math.exp(a) - gain) < 0.01, res.exposure
    assert abs(b - bias) < 0.005, res.exposure
    rel = inverse(res.pose_c2w) @ gt
    assert float(rel[:3, 3].norm()) < 1e-3
    # without the exposure model the same frame is fitted worse
    off = FineTracker(TrackingConfig(solver="gauss_newton", gn_iters=15, exposure=False), RCFG, INTR,
                      torch.device("cpu")).track(gmap, rgb, out.depth, torch.ones_like(out.depth, dtype=torch.bool), start)
    assert off.loss_best > 3 * res.loss_best


def test_normal_equations_match_autograd_of_the_irls_cost(scene):
    """The assembled gradient g equals autograd's gradient of the IRLS quadratic (weights frozen) w.r.t. a linear
    model of the residuals in (xi, a, b): an independent check of the assembly and the weighting."""
    gmap, out = scene
    g0 = torch.Generator().manual_seed(3)
    rgb = (out.color + 0.03 * torch.randn(out.color.shape, generator=g0)).double()
    depth = (out.depth + 0.01 * torch.randn(out.depth.shape, generator=g0)).double()
    color, sdepth = out.color.double(), out.depth.double()
    jac = render_pose_jacobian(color, sdepth, out.alpha.double(), INTR)
    mask = torch.ones_like(depth, dtype=torch.bool)
    mask[:5] = False
    res = Residuals(color - rgb, sdepth - depth, mask, mask & (depth > 0))
    H, g = normal_equations(res, jac, color, 1.0, True, 0.5, 1.0, 0.02, 0.01)
    p = torch.zeros(8, dtype=torch.float64, requires_grad=True)
    rc = res.color + (jac.color * p[:6]).sum(-1) + p[6] * color + p[7]
    rd = res.depth + (jac.depth * p[:6]).sum(-1)
    vc = (mask & jac.valid)[None].expand_as(rc)
    vd = res.depth_mask & jac.valid
    wc = 0.5 / (3 * mask.sum()) / res.color.abs().clamp_min(0.02)
    wd = 1.0 / res.depth_mask.sum() / res.depth.abs().clamp_min(0.01)
    q = 0.5 * (wc * rc * rc)[vc].sum() + 0.5 * (wd * rd * rd)[vd].sum()
    (grad,) = torch.autograd.grad(q, p, create_graph=True)
    assert torch.allclose(g, grad.detach(), rtol=1e-6, atol=1e-12)
    Hrow = torch.autograd.grad(grad[0], p, retain_graph=True)[0]
    assert torch.allclose(H[0], Hrow, rtol=1e-6, atol=1e-12)
    assert weighted_l1(res, 0.5, 1.0) > 0
