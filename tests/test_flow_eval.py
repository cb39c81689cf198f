"""The correspondence benchmark's scoring (dgslam/eval/flow.py) against hand-made operators: an operator that
returns the ground truth scores EPE 0 on static cells; cells the ground-truth dynamic mask touches are left out of the
EPE and scored by the weight given to them; a recurrent operator's later steps start from its earlier targets."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from dgslam.data.frame import Frame
from dgslam.eval.flow import cell_ground_truth, evaluate_pairs
from dgslam.frontend.operators import FlowRevision
from dgslam.geometry.camera import Intrinsics

INTR = Intrinsics(fx=100.0, fy=100.0, cx=31.5, cy=23.5, width=64, height=48)


def _frames(n=2):
    rgb = np.random.default_rng(0).random((48, 64, 3)).astype(np.float32)
    return {k: Frame(index=k, timestamp=float(k), rgb=rgb, depth=np.full((48, 64), 2.0, np.float32), intrinsics=INTR,
                     name=str(k)) for k in range(n)}


def _poses():
    P = np.tile(np.eye(4), (2, 1, 1))
    P[1, 0, 3] = 0.05  # 5 cm to the right: 2.5 px at 2 m
    return P


class _Oracle:
    """Returns the ground-truth correspondences, ``bad`` grid cells off by 1 cell, with weight ``w`` there and 1
    elsewhere; counts its calls and remembers the coords it was given."""

    def __init__(self, frames, poses, bad: np.ndarray, w: float):
        self.frames, self.poses, self.bad, self.w, self.calls, self.seen = frames, poses, torch.as_tensor(bad), w, 0, []

    def add_frame(self, *a):
        pass

    def remove_frame(self, *a):
        pass

    def update(self, ii, jj, coords, valid):
        self.calls += 1
        self.seen.append(coords.clone())
        tg, wt = [], []
        for a, b in zip(ii.tolist(), jj.tolist()):
            T = torch.linalg.inv(torch.from_numpy(self.poses[b])) @ torch.from_numpy(self.poses[a])
            c, _ = cell_ground_truth(torch.from_numpy(self.frames[a].depth), INTR, T)
            c = c + self.bad[..., None] * torch.tensor([1.0, 0.0])
            tg.append(c)
            wt.append(torch.where(self.bad, self.w, 1.0)[..., None].expand(-1, -1, 2))
        return FlowRevision(torch.stack(tg), torch.stack(wt).float())


def test_dynamic_cells_are_scored_by_their_weight_not_their_epe():
    frames, P = _frames(), _poses()
    bad = np.zeros((6, 8), bool)
    bad[1:3, 2:4] = True  # 4 cells of a 'moving object'
    mask = np.zeros((48, 64), bool)
    mask[8:24, 16:32] = True  # exactly those cells' blocks
    op = _Oracle(frames, P, bad, w=0.2)
    without = evaluate_pairs(op, frames, P, INTR, [(0, 1)], "gt")
    assert without.dynamic_cells == 0 and np.isnan(without.weight_dynamic)
    assert without.epe_untrusted_median == pytest.approx(8.0, abs=1e-3)  # the wrong cells count unless marked ...
    with_masks = evaluate_pairs(op, frames, P, INTR, [(0, 1)], "gt", dynamic={0: mask, 1: mask})
    # ... and are left out when the ground truth marks them: 4 cells in each direction
    assert with_masks.dynamic_cells == 8
    assert with_masks.epe_mean == pytest.approx(0.0, abs=1e-4) and with_masks.coverage == 1.0
    assert with_masks.weight_dynamic == pytest.approx(0.2) and with_masks.trusted_dynamic == 0.0
    assert with_masks.weight_static == pytest.approx(1.0)
    assert with_masks.cells == without.cells - 8


def test_steps_repeat_the_induced_coords():
    """Each of the ``steps`` calls gets the same induced coords (the operator's own state carries its estimate): a
    DROID-style operator returns coords + delta, so feeding its target back as coords would add delta twice."""
    frames, P = _frames(), _poses()
    op = _Oracle(frames, P, np.zeros((6, 8), bool), w=1.0)
    evaluate_pairs(op, frames, P, INTR, [(0, 1)], "zero", steps=3)
    assert op.calls == 3
    T = torch.linalg.inv(torch.from_numpy(P[1])) @ torch.from_numpy(P[0])
    c, _ = cell_ground_truth(torch.from_numpy(frames[0].depth), INTR, T)
    assert not torch.allclose(op.seen[0][0], c, atol=1e-3)  # the first call starts from the identity motion ...
    assert torch.equal(op.seen[1][0], op.seen[0][0]) and torch.equal(op.seen[2][0], op.seen[0][0])  # ... and so do all
