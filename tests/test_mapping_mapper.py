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


def _shifted(k: int, dx: float) -> MapKeyframe:
    kf = _keyframe()
    pose = torch.eye(4, dtype=torch.float64)
    pose[0, 3] = dx
    return MapKeyframe(k, kf.rgb.roll(k, 1), kf.depth, kf.static, pose, exposure=(0.01 * k, 0.0))


def test_state_dict_round_trip_continues_exactly(tmp_path):
    """A checkpoint of the mapper (map, Adam moments, keyframes, exposures) through the blob store continues as if
    never stopped: the next keyframe gives bit-identical parameters and optimiser state."""
    from dgslam.slam import checkpoint as ck

    cfg = MappingConfig(iters=4, first_iters=6, min_iters=2)
    a = Mapper(cfg, RenderConfig(), INTR, torch.device("cpu"))
    a.map_keyframe(_shifted(0, 0.0))
    a.map_keyframe(_shifted(1, 0.02))
    store = ck.BlobStore(tmp_path / "blobs")
    token = store.begin()
    data, _ = ck.dumps(a.state_dict(), store, token)
    store.end(token)
    b = Mapper(cfg, RenderConfig(), INTR, torch.device("cpu"))
    b.load_state_dict(ck.loads(data, store))
    for m in (a, b):
        m.map_keyframe(_shifted(2, 0.04))
    for (na, pa), (nb, pb) in zip(a.gmap.named_parameters(), b.gmap.named_parameters()):
        assert na == nb and torch.equal(pa, pb)
    sa, sb = a.gmap.optimizer.state_dict(), b.gmap.optimizer.state_dict()
    assert sa["param_groups"] == sb["param_groups"] and len(sa["state"]) == 6  # every group has Adam moments
    for i in sa["state"]:
        for key in sa["state"][i]:
            assert torch.equal(sa["state"][i][key], sb["state"][i][key])
    assert a.order == b.order and a.exposure(2) == b.exposure(2) and torch.equal(a.birth, b.birth)
    with pytest.raises(ValueError, match="version 0"):
        b.load_state_dict({**a.state_dict(), "version": 0})
