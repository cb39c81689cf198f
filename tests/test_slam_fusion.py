"""tracking.fusion: evidence -- the fine pose is followed from the coarse one only as far as the front end's flow
evidence allows (dgslam.tracking.hybrid; stub flow cost and tracker with known cost landscapes)."""
from __future__ import annotations

import math
from types import SimpleNamespace

import torch

from dgslam.geometry import se3
from dgslam.tracking.config import TrackingConfig
from dgslam.tracking.fine import TrackingResult
from dgslam.tracking.hybrid import HybridRefiner


class _Fuse:
    """The refiner's fusion step with stub costs: ``flow_cost(P)`` (the front end's) and ``map_cost(P)``."""

    def __init__(self, flow_cost, map_cost):
        cfg = TrackingConfig(fusion="evidence", fusion_steps=4, fusion_flow_tolerance=0.1)
        self.refiner = HybridRefiner(cfg, SimpleNamespace(cost=lambda gmap, pixels, P, exposure: map_cost(P)))
        self.flow_cost = lambda idx, P: flow_cost(P)

    def _fuse(self, index, coarse, tracking):
        self.refiner._fuse(index, coarse, tracking, None, None, self.flow_cost)


def _slam(flow_cost, map_cost):
    return _Fuse(flow_cost, map_cost)


def _fine():
    return se3.se3_exp(torch.tensor([0.01, 0.0, 0.0, 0.0, 0.0, 0.0], dtype=torch.float64))


def test_flow_evidence_limits_how_far_the_fine_pose_is_followed():
    coarse = torch.eye(4, dtype=torch.float64)
    # flow cost: a bowl around the coarse pose, doubling at the fine one; map cost: falling towards the fine one
    flow = lambda P: 1.0 + 1e4 * float(P[0, 3]) ** 2  # noqa: E731
    mapc = lambda P: 1.0 - 10.0 * float(P[0, 3])  # noqa: E731
    tr = TrackingResult(_fine(), True)
    _slam(flow, mapc)._fuse(0, coarse, tr)
    assert tr.fusion_t == 0.25  # 2.5 mm: flow cost 1.0625 <= 1.1; 5 mm would be 1.25
    assert math.isclose(float(tr.pose_c2w[0, 3]), 0.0025, abs_tol=1e-9)


def test_fine_pose_kept_when_the_flow_agrees_or_has_no_evidence():
    coarse = torch.eye(4, dtype=torch.float64)
    mapc = lambda P: 1.0 - 10.0 * float(P[0, 3])  # noqa: E731
    tr = TrackingResult(_fine(), True)
    _slam(lambda P: 1.0, mapc)._fuse(0, coarse, tr)  # flat flow cost: no objection
    assert tr.fusion_t == 1.0 and torch.equal(tr.pose_c2w, _fine())
    tr2 = TrackingResult(_fine(), True)
    _slam(lambda P: float("nan"), mapc)._fuse(0, coarse, tr2)  # no flow edges on this keyframe: the map decides
    assert tr2.fusion_t == 1.0


def test_coarse_pose_kept_when_flow_objects_everywhere():
    coarse = torch.eye(4, dtype=torch.float64)
    tr = TrackingResult(_fine(), True)
    _slam(lambda P: 1.0 + 1e6 * float(P[0, 3]) ** 2, lambda P: 1.0 - float(P[0, 3]))._fuse(0, coarse, tr)
    assert tr.fusion_t == 0.0 and torch.equal(tr.pose_c2w, coarse)
