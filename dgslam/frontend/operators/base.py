"""Flow update operators of the DROID-style front end: the protocol the factor graph calls.

An update operator revises, for each edge (ii[e] -> jj[e]) of the factor graph, the
correspondence of every 1/8-grid cell of frame ii[e] in frame jj[e], starting from the
correspondence the current poses and depths induce, and says how much to trust it.

Grid convention: frames are H x W (divisible by 8); the 1/8 grid has h = H/8, w = W/8
cells, with intrinsics ``intr.scaled(W // 8, H // 8)``; cell k is centred on full-res
coordinate 8k + 3.5. All coords/targets are 1/8-grid pixel coordinates, x then y.

Implementations: :class:`dgslam.frontend.operators.classical.ClassicalUpdate` (weight-free,
OpenCV dense optical flow) and :class:`dgslam.frontend.operators.droid.DroidUpdate` (the DROID
network, loaded from ``droid.pth``). :func:`dgslam.frontend.operators.make_update_operator` picks
one from the config. An operator whose frames can be shared by independent copies also implements
:class:`SharesFrames` (the trajectory filler then places frames in parallel).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Optional, Protocol, runtime_checkable

import torch

Tensor = torch.Tensor


@dataclass
class FlowRevision:
    """Output of :meth:`UpdateOperator.update` for E edges.

    target: [E, h, w, 2] corrected correspondence p*_ij of cells of frame ii[e] in frame jj[e]
        (1/8-grid pixel coords, x then y)
    weight: [E, h, w, 2] confidence in [0, 1] (Sigma_ij = diag(weight)); 0 = no information
    damping: [U, h, w] DROID's eta per unique source frame (None for the classical operator)
    damping_frames: [U] frame ids the damping rows belong to
    """

    target: Tensor  # [E, h, w, 2] corrected correspondence p*_ij (1/8-grid pixel coords, x then y)
    weight: Tensor  # [E, h, w, 2] confidence in [0, 1] (Sigma_ij = diag(weight)); 0 = no information
    damping: Optional[Tensor] = None  # [U, h, w] DROID's eta per unique source frame (None for classical)
    damping_frames: Optional[Tensor] = None  # [U] frame ids the damping rows belong to


@runtime_checkable
class UpdateOperator(Protocol):
    """What the factor graph needs from a flow update operator."""

    def add_frame(self, idx: int, image: Tensor, depth: Optional[Tensor]) -> None:
        """Register frame ``idx``: image [3, H, W] float RGB in [0, 1]; depth [H, W] metres (0 invalid) or None."""
        ...

    def remove_frame(self, idx: int) -> None:
        """Forget frame ``idx`` and everything cached for it (also its edges' state)."""
        ...

    def update(self, ii: Tensor, jj: Tensor, coords: Tensor, valid: Tensor) -> FlowRevision:
        """Revise the correspondences of E edges.

        ii, jj: [E] long frame ids (both added); coords: [E, h, w, 2] correspondence induced by
        the current poses/depths (1/8-grid pixel coords); valid: [E, h, w] bool (point in front of
        camera jj). Returns a :class:`FlowRevision`.
        """
        ...

    def drop_edges(self, ii: Tensor, jj: Tensor) -> None:
        """Forget per-edge state (DROID's hidden states) of the edges (ii[e], jj[e])."""
        ...

    def retire_edges(self, ii: Tensor, jj: Tensor) -> None:
        """The edges (ii[e], jj[e]) leave the active graph (they may be proposed again later): drop their
        state, or keep what would serve them again unchanged (the classical operator's cached flows)."""
        ...

    def has_pair(self, idx_a: int, idx_b: int) -> bool:
        """Whether the edge (idx_a, idx_b) has state that serves it without new per-pair work (the classical
        operator's cached flow, the network's live hidden state and correlation volume): the front end's
        ``max_new_pairs`` budget counts the pairs that do not."""
        ...

    def mean_flow(self, idx_a: int, idx_b: int, weight: Optional[Tensor] = None) -> float:
        """Mean optical-flow magnitude (full-res pixels) from frame ``idx_a`` to ``idx_b`` (motion filter);
        ``weight [H/8, W/8]``: cell weights over ``idx_a``'s 1/8 grid (its static cells; None = every pixel alike)."""
        ...

    def state_dict(self) -> dict[str, Any]:
        """The operator's per-frame and per-edge state as plain containers (dicts/lists of tensors, numpy arrays,
        ints, floats); what it was built with (config, network weights) is not part of it."""
        ...

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Become the operator :meth:`state_dict` described (an operator built with the same config)."""
        ...


@runtime_checkable
class SharesFrames(Protocol):
    """An optional capability: operators whose frames can be used by independent copies (the classical operator's
    cached images are never changed once made). The trajectory filler then places frames with one copy per thread."""

    def adopt_frame(self, idx: int, other: Any) -> None:
        """Use frame ``idx`` as ``other`` (an operator of the same kind) holds it, without computing it again."""
        ...

    def spawn(self) -> Any:
        """A new operator of the same kind and config, holding no frames."""
        ...


class FramePairCache:
    """The bookkeeping both operators share: per-frame state ``_frames`` (index -> dict) and per-pair state ``_pairs``
    ((a, b) -> dict: a classical pair's cached flow, a DROID edge's hidden state and correlation volume)."""

    def __init__(self):
        self._frames: dict[int, dict] = {}
        self._pairs: dict[tuple[int, int], dict] = {}

    def remove_frame(self, idx: int) -> None:
        """Drop frame ``idx`` and the state of every pair that involves it."""
        self._frames.pop(idx, None)
        for key in [k for k in self._pairs if idx in k]:
            del self._pairs[key]

    def drop_edges(self, ii: Tensor, jj: Tensor) -> None:
        """Forget the state of the pairs (ii[e], jj[e])."""
        for a, b in zip(ii.tolist(), jj.tolist()):
            self._pairs.pop((a, b), None)

    def has_pair(self, idx_a: int, idx_b: int) -> bool:
        """Whether the pair has state here (a cached flow, or a live DROID edge)."""
        return (idx_a, idx_b) in self._pairs

