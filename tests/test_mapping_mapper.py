"""The Mapper's first-frame initialisation (paper 3.4) and the Gaussian cap, without optimisation (no renders)."""
from __future__ import annotations

import logging

import pytest
import torch

from dgslam.gaussians.sh import sh_dc_to_rgb
from dgslam.geometry.camera import Intrinsics, backproject
from dgslam.mapping.config import MappingConfig
from dgslam.mapping.keyframe import MapKeyframe
from dgslam.mapping.mapper import Mapper
from dgslam.render.config import RenderConfig

INTR = Intrinsics(40.0, 40.0, 19.5, 14.5, 40, 30)


def _keyframe():
    g = torch.Generator().manual_seed(0)
    rgb = torch.rand(3, 30, 40, generator=g)
    depth = torch.full((30, 40), 2.0)
    depth[0, :] = 0.0  # invalid row
    static = torch.ones(30, 40, dtype=torch.bool)
    static[10:20, 10:20] = False  # a dynamic object
    return MapKeyframe(0, rgb, depth, static, torch.eye(4, dtype=torch.float64))


def test_first_frame_initialisation_follows_the_paper():
    cfg = MappingConfig(iters=0, first_iters=0, prune_enabled=False, radius_min=0.2, radius_max=0.2)
    m = Mapper(cfg, RenderConfig(), INTR, torch.device("cpu"))
    kf = _keyframe()
    stats = m.map_keyframe(kf)
    g = m.gmap
    assert len(g) == stats.added_stage1 > 50
    # identity rotation, opacity 0.1, isotropic scale
    assert torch.allclose(g.rotations, torch.tensor([0.0, 0.0, 0.0, 1.0]).expand(len(g), 4))
    assert torch.allclose(g.opacities, torch.full((len(g),), 0.1), atol=1e-6)
    assert torch.allclose(g.log_scales[:, 0], g.log_scales[:, 2])
    # every centre is a back-projected static, valid pixel, coloured by it
    pts = backproject(kf.depth, INTR).reshape(-1, 3)
    ok = (kf.static & (kf.depth > 0)).reshape(-1)
    d = torch.cdist(g.means.detach().double(), pts.double(), compute_mode="donot_use_mm_for_euclid_dist")
    j = d.argmin(1)
    assert float(d.min(1).values.max()) < 1e-5
    assert bool(ok[j].all())
    assert torch.allclose(sh_dc_to_rgb(g.sh_dc.detach()[:, 0]), kf.rgb.reshape(3, -1)[:, j].T, atol=1e-5)
    # the halved radius (0.5 * 0.2 m) is respected between the new Gaussians, and it thins the pixel grid
    mm = g.means.detach().double()
    dd = torch.cdist(mm, mm, compute_mode="donot_use_mm_for_euclid_dist") + torch.eye(len(g), dtype=torch.float64)
    assert float(dd.min()) >= cfg.radius_min * cfg.first_radius_factor - 1e-9
    assert len(g) < int(ok.sum())


def test_gaussian_cap_binds_with_a_message(caplog):
    cfg = MappingConfig(iters=0, first_iters=0, prune_enabled=False, max_gaussians=50)
    m = Mapper(cfg, RenderConfig(), INTR, torch.device("cpu"))
    with caplog.at_level(logging.WARNING, logger="dgslam.mapping"):
        stats = m.map_keyframe(_keyframe())
    assert len(m) == 50 and stats.dropped_by_cap > 0
    assert "mapping.max_gaussians=50" in caplog.text


def test_wrong_resolution_is_refused():
    m = Mapper(MappingConfig(iters=0), RenderConfig(), INTR.scaled(20, 15), torch.device("cpu"))
    with pytest.raises(ValueError, match="map resolution"):
        m.map_keyframe(_keyframe())


def test_joint_refinement_pulls_a_perturbed_keyframe_pose_back():
    """Three keyframes rendered from a known map at known poses; one pose is stored 1 cm / 0.6 deg off. The joint
    refinement of poses and map moves it back towards the truth and leaves the gauge keyframe where it was."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from render_scenes import textured_wall_scene

    from dgslam.geometry.se3 import inverse, se3_exp
    from dgslam.render import render_from_config

    intr = Intrinsics(60.0, 60.0, 31.5, 23.5, 64, 48)
    rcfg = RenderConfig(sh_degree=0)
    m = Mapper(MappingConfig(iters=0, first_iters=0, add_enabled=False, prune_enabled=False, exposure=False, trust=False),
               rcfg, intr, torch.device("cpu"))
    m.gmap = textured_wall_scene(texture_scale=0.6, jitter=0.02)
    m.gmap.make_optimizer({k: 0.0 for k in ("means", "log_scales", "quats", "opacity_logits", "sh_dc", "sh_rest")})
    truth = {}
    for k, x in enumerate([0.0, 0.05, 0.1]):
        T = torch.eye(4, dtype=torch.float64)
        T[0, 3] = x
        with torch.no_grad():
            out = render_from_config(m.gmap, intr, inverse(T).float(), rcfg)
        truth[k] = T
        stored = T
        if k == 2:
            stored = se3_exp(torch.tensor([0.01, -0.005, 0.0, 0.0, 0.01, 0.0], dtype=torch.float64)) @ T
        m.map_keyframe(MapKeyframe(k, out.color, out.depth, torch.ones(48, 64, dtype=torch.bool), stored))
    before = float((m.keyframes[2].pose_c2w[:3, 3] - truth[2][:3, 3]).norm())
    poses = m.refine_jointly([0, 1, 2], iters=150, lr_translation=5e-4, lr_rotation=5e-4)
    after = float((poses[2][:3, 3] - truth[2][:3, 3]).norm())
    assert after < 0.3 * before, (before, after)
    assert torch.equal(poses[0], truth[0])  # the gauge
    assert float((poses[1][:3, 3] - truth[1][:3, 3]).norm()) < 0.003
