"""tracking.fusion: evidence -- the fine pose is followed from the coarse one only as far as the front end's flow
evidence allows (stub front end and tracker with known cost landscapes)."""
from __future__ import annotations

import math
from types import SimpleNamespace

import torch

from dgslam.geometry import se3
from dgslam.slam.config import SLAMConfig
from dgslam.slam.pipeline import DGSLAM
from dgslam.tracking.fine import TrackingResult


def _slam(flow_cost, map_cost):
    s = DGSLAM.__new__(DGSLAM)
    s.cfg = SLAMConfig()
    s.cfg.tracking.fusion = "evidence"
    s.cfg.tracking.fusion_steps = 4
    s.cfg.tracking.fusion_flow_tolerance = 0.1
    s.frontend = SimpleNamespace(flow_cost=lambda idx, P: flow_cost(P))
    s.tracker = SimpleNamespace(cost=lambda gmap, P, exposure: map_cost(P))
    s.mapper = SimpleNamespace(gmap=None)
    s.timing = {"tracking": 0.0}
    return s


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
