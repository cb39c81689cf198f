"""The mesh filter: the depth spread of blended Gaussians is ~0 on one surface and large where two surfaces blend."""
from types import SimpleNamespace

import torch

from dgslam.gaussians.map import GaussianMap
from dgslam.geometry.camera import Intrinsics
from dgslam.render import render_from_config
from dgslam.render.config import RenderConfig
from dgslam.eval.mesh import depth_spread, rendered_views


def _mapper(points, scale):
    g = GaussianMap.empty()
    g.add_points(torch.as_tensor(points, dtype=torch.float32), torch.full((len(points), 3), 0.5), scale=scale, opacity=0.6)
    intr = Intrinsics(fx=40.0, fy=40.0, cx=15.5, cy=11.5, width=32, height=24)
    rc = RenderConfig(backend="torch")
    m = SimpleNamespace(gmap=g, intr=intr, render_cfg=rc, keyframes={0: SimpleNamespace(pose_c2w=torch.eye(4, dtype=torch.float64))})
    m.render = lambda pose, **kw: render_from_config(g, intr, torch.linalg.inv(pose).to(torch.float32), rc, **kw)
    return m


@torch.no_grad()
def test_depth_spread_single_surface_vs_two_layers():
    xs = torch.linspace(-0.5, 0.5, 11)
    grid = torch.stack(torch.meshgrid(xs, xs, indexing="ij"), -1).reshape(-1, 2)
    wall = torch.cat([grid, torch.full((len(grid), 1), 2.0)], 1)
    one = _mapper(wall, 0.06)
    out = one.render(torch.eye(4, dtype=torch.float64))
    s1 = depth_spread(one, torch.eye(4, dtype=torch.float64), out)
    centre = s1[8:16, 12:20]
    assert float(centre.max()) < 0.01
    # a sparse half-transparent layer 1 m in front: the pixels blend both depths
    front = torch.cat([grid[::3], torch.full((len(grid[::3]), 1), 1.0)], 1)
    two = _mapper(torch.cat([wall, front]), 0.06)
    out2 = two.render(torch.eye(4, dtype=torch.float64))
    s2 = depth_spread(two, torch.eye(4, dtype=torch.float64), out2)
    assert float(s2[8:16, 12:20].max()) > 0.2
    # rendered_views drops exactly those pixels when the filter is on
    (_, d_off, _), = rendered_views(two, [0], 0.5, 0.0)
    (_, d_on, _), = rendered_views(two, [0], 0.5, 0.2)
    assert (d_on > 0).sum() < (d_off > 0).sum()
    assert ((d_on > 0) <= (d_off > 0)).all()
