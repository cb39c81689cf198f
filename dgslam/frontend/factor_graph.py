"""The factor graph of the front end: which keyframe pairs (edges) the bundle adjustment uses.

Edges are directed pairs of keyframe FRAME INDICES (ii -> jj: cells of ii matched in jj).
The selection follows DROID-SLAM's ``factor_graph.add_proximity_factors`` (rewritten):
neighbour edges to the ``radius + 1`` previous keyframes in both directions, plus proximity
edges between the newest keyframes and older ones of the window in order of increasing flow
distance (below ``thresh``), with non-maximum suppression around existing edges, at most
``max_factors`` edges; the oldest edges are retired when the count is exceeded, and edges older
than ``max_age`` updates become *inactive*: their last target and weight are kept and still
enter the bundle adjustment (no new flow is computed for them).

The motion-mask weighting of the residuals and the 1/8-grid masks and depths are in :mod:`dgslam.frontend.cells`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import torch

Tensor = torch.Tensor


# ----------------------------------------------------------------------------- edge bookkeeping
@dataclass
class EdgeData:
    """Edges of the last update: ii, jj [E] frame indices; target, weight [E, h, w, 2] (grid pixels, [0, 1]);
    coords [E, h, w, 2] the correspondence induced by the poses/depths before that update."""

    ii: Tensor
    jj: Tensor
    target: Tensor
    weight: Tensor
    coords: Optional[Tensor] = None


class FactorGraph:
    """Active edges (with ages) and inactive edges (frozen target/weight) between keyframes."""

    def __init__(self, max_factors: int, max_age: int, device: torch.device, max_inactive: int = -1):
        self.max_factors = max_factors
        self.max_age = max_age
        self.max_inactive = max_inactive  # most inactive edges kept (the newest retired); -1 = no bound
        self.device = device
        self.ii = torch.zeros(0, dtype=torch.long, device=device)
        self.jj = torch.zeros(0, dtype=torch.long, device=device)
        self.age = torch.zeros(0, dtype=torch.long, device=device)
        # inactive edges: their last revision
        self.ii_inac = torch.zeros(0, dtype=torch.long, device=device)
        self.jj_inac = torch.zeros(0, dtype=torch.long, device=device)
        self.target_inac: Optional[Tensor] = None
        self.weight_inac: Optional[Tensor] = None
        self.last: Optional[EdgeData] = None

    def __len__(self) -> int:
        return int(self.ii.numel())

    def state_dict(self) -> dict:
        """The edges as plain data: active ``ii, jj, age`` [E], inactive ``ii_inac, jj_inac`` [E'] with their
        ``target_inac, weight_inac`` (None when there never was one), and ``last`` (the last update's edges as a
        dict of :class:`EdgeData`'s fields, or None). The bounds come from the config."""
        last = None if self.last is None else {"ii": self.last.ii, "jj": self.last.jj, "target": self.last.target,
                                               "weight": self.last.weight, "coords": self.last.coords}
        return {"ii": self.ii, "jj": self.jj, "age": self.age, "ii_inac": self.ii_inac, "jj_inac": self.jj_inac,
                "target_inac": self.target_inac, "weight_inac": self.weight_inac, "last": last}

    def load_state_dict(self, state: dict) -> None:
        self.ii, self.jj, self.age = state["ii"], state["jj"], state["age"]
        self.ii_inac, self.jj_inac = state["ii_inac"], state["jj_inac"]
        self.target_inac, self.weight_inac = state["target_inac"], state["weight_inac"]
        last = state["last"]
        self.last = None if last is None else EdgeData(last["ii"], last["jj"], last["target"], last["weight"],
                                                       last["coords"])

    def pairs(self) -> set[tuple[int, int]]:
        return set(zip(self.ii.tolist(), self.jj.tolist()))

    def add(self, pairs: list[tuple[int, int]], on_drop: Callable[[Tensor, Tensor], None], remove_old: bool) -> None:
        """Add new directed edges (duplicates and self-edges ignored); when ``remove_old`` and the
        total exceeds ``max_factors``, the oldest active edges become inactive."""
        have = self.pairs()
        new = []
        for p in pairs:
            if p[0] != p[1] and p not in have:
                have.add(p)
                new.append(p)
        if not new:
            return
        if remove_old and len(self) + len(new) > self.max_factors:
            n = len(self) + len(new) - self.max_factors
            order = torch.argsort(self.age, descending=True, stable=True)[:n]
            m = torch.zeros(len(self), dtype=torch.bool, device=self.device)
            m[order] = True
            self.retire(m, on_drop)
        t = torch.tensor(new, dtype=torch.long, device=self.device)
        self.ii = torch.cat([self.ii, t[:, 0]])
        self.jj = torch.cat([self.jj, t[:, 1]])
        self.age = torch.cat([self.age, torch.zeros(len(new), dtype=torch.long, device=self.device)])

    def retire(self, mask: Tensor, on_drop: Callable[[Tensor, Tensor], None]) -> None:
        """Make the active edges in ``mask`` inactive, keeping their last target/weight if known."""
        if not bool(mask.any()):
            return
        ii, jj = self.ii[mask], self.jj[mask]
        if self.last is not None and self.last.ii.numel():
            key_last = self.last.ii * 1_000_000 + self.last.jj
            key = ii * 1_000_000 + jj
            hit = (key[:, None] == key_last[None, :])
            has = hit.any(1)
            src = hit.float().argmax(1)
            if bool(has.any()):
                t, w = self.last.target[src[has]], self.last.weight[src[has]]
                if self.ii_inac.numel():  # one inactive copy per pair: the newest replaces an older one
                    old = torch.isin(self.ii_inac * 1_000_000 + self.jj_inac, key[has])
                    if bool(old.any()):
                        self._keep_inactive(~old)
                self.ii_inac = torch.cat([self.ii_inac, ii[has]])
                self.jj_inac = torch.cat([self.jj_inac, jj[has]])
                self.target_inac = t if self.target_inac is None else torch.cat([self.target_inac, t])
                self.weight_inac = w if self.weight_inac is None else torch.cat([self.weight_inac, w])
                extra = self.ii_inac.numel() - self.max_inactive
                if self.max_inactive >= 0 and extra > 0:  # the oldest retired go first
                    keep = torch.ones(self.ii_inac.numel(), dtype=torch.bool, device=self.device)
                    keep[:extra] = False
                    self._keep_inactive(keep)
        on_drop(ii, jj)
        self._keep(~mask)

    def _keep(self, keep: Tensor) -> None:
        self.ii, self.jj, self.age = self.ii[keep], self.jj[keep], self.age[keep]

    def retire_old(self, on_drop: Callable[[Tensor, Tensor], None]) -> None:
        self.retire(self.age > self.max_age, on_drop)

    def remove_frame(self, frame: int, on_drop: Callable[[Tensor, Tensor], None]) -> None:
        """Delete every edge (active or inactive) touching ``frame``."""
        m = (self.ii == frame) | (self.jj == frame)
        if bool(m.any()):
            on_drop(self.ii[m], self.jj[m])
            self._keep(~m)
        if self.ii_inac.numel():
            k = (self.ii_inac != frame) & (self.jj_inac != frame)
            self.ii_inac, self.jj_inac = self.ii_inac[k], self.jj_inac[k]
            self.target_inac, self.weight_inac = self.target_inac[k], self.weight_inac[k]

    def _keep_inactive(self, keep: Tensor) -> None:
        self.ii_inac, self.jj_inac = self.ii_inac[keep], self.jj_inac[keep]
        self.target_inac, self.weight_inac = self.target_inac[keep], self.weight_inac[keep]

    def prune_inactive(self, frames: set[int]) -> None:
        """Drop the inactive edges with a frame outside ``frames`` (they will not enter a BA again)."""
        if self.ii_inac.numel():
            k = self.inactive_within(frames)
            if not bool(k.all()):
                self._keep_inactive(k)

    def inactive_within(self, frames: set[int]) -> Tensor:
        """Bool [E_inac]: inactive edges whose both frames are in ``frames``."""
        if not self.ii_inac.numel():
            return torch.zeros(0, dtype=torch.bool, device=self.device)
        fr = torch.tensor(sorted(frames), dtype=torch.long, device=self.device)
        return torch.isin(self.ii_inac, fr) & torch.isin(self.jj_inac, fr)


def _nms_radius(i: int, j: int, nms: int) -> int:
    # DROID's suppression ball: L1 radius min(|i - j| - 2, nms), at least 0
    return max(min(abs(i - j) - 2, nms), 0)


def select_proximity_edges(
    num_kf: int,
    t0: int,
    t1: int,
    dist: Tensor,
    existing: list[tuple[int, int]],
    radius: int,
    nms: int,
    thresh: float,
    max_factors: int,
) -> list[tuple[int, int]]:
    """DROID's edge proposal, on keyframe POSITIONS 0..num_kf-1 (oldest first).

    Args:
        num_kf: keyframes in the store (t).
        t0: first source position considered (the newest keyframes are ``[t0, t)``).
        t1: first target position considered (the window is ``[t1, t)``).
        dist: [t - t0, t - t1] flow distance (grid pixels) from source to target.
        existing: current edges as position pairs (suppress proposals near them).
        radius: neighbour edges go to the ``radius + 1`` previous keyframes.
        nms: suppression radius (keyframes) around chosen and existing edges.
        thresh: proximity edges need a distance below this (grid pixels).
        max_factors: stop proposing once this many edges are proposed.
    Returns:
        directed position pairs (both directions of every chosen pair).
    """
    t = num_kf
    d = dist.clone().double()
    ii = torch.arange(t0, t)[:, None].expand(t - t0, t - t1)
    jj = torch.arange(t1, t)[None, :].expand(t - t0, t - t1)
    d[ii - radius < jj] = float("inf")
    d[d > 100] = float("inf")

    def suppress(i: int, j: int) -> None:
        r = _nms_radius(i, j, nms)
        for di in range(-r, r + 1):
            for dj in range(-r, r + 1):
                if abs(di) + abs(dj) <= r:
                    i1, j1 = i + di, j + dj
                    if t0 <= i1 < t and t1 <= j1 < t:
                        d[i1 - t0, j1 - t1] = float("inf")

    for i, j in existing:
        suppress(i, j)
    es: list[tuple[int, int]] = []
    for i in range(t0, t):
        for j in range(max(i - radius - 1, 0), i):
            es += [(i, j), (j, i)]
            if t1 <= j:
                d[i - t0, j - t1] = float("inf")
    flat = d.flatten()
    order = torch.argsort(flat, stable=True)
    for k in order.tolist():
        if not flat[k] <= thresh:  # also skips inf (suppressed later in this loop)
            continue
        if len(es) > max_factors:
            break
        i, j = t0 + k // (t - t1), t1 + k % (t - t1)
        if not d[i - t0, j - t1] <= thresh:
            continue
        es += [(i, j), (j, i)]
        suppress(i, j)
    return es


def limit_new_pairs(
    es: list[tuple[int, int]],
    known: Callable[[int, int], bool],
    budget: int,
    keep: Callable[[int, int], bool],
) -> list[tuple[int, int]]:
    """Bound the flow work one proposal adds: keep at most ``budget`` pairs that are not ``known``.

    Args:
        es: proposed directed pairs, in proposal order (:func:`select_proximity_edges`: neighbour pairs first, then
            proximity pairs by increasing distance).
        known: whether the directed pair (i, j) already has state that serves it (an active edge, a cached flow).
        budget: most unordered pairs needing new work that are kept (< 0: no bound).
        keep: pairs kept whatever the budget (and not counted against it): the new keyframe's neighbours.
    Returns:
        the kept pairs of ``es``, in order; a pair's two directions are kept or dropped together.
    """
    if budget < 0:
        return list(es)
    fresh: set[frozenset] = set()  # only grows: a pair dropped once is dropped in its other direction too
    out = []
    for i, j in es:
        key = frozenset((i, j))
        if key not in fresh and not (keep(i, j) or keep(j, i)) and not (known(i, j) and known(j, i)):
            if len(fresh) >= budget:
                continue
            fresh.add(key)
        out.append((i, j))
    return out

