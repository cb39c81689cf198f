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
