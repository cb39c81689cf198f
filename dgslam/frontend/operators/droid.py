"""The learned flow update operator: DROID-SLAM's network as an :class:`UpdateOperator`.

Per frame (``add_frame``): feature map ``fmap`` (fnet), initial hidden state ``net`` (tanh half of
cnet) and context input ``inp`` (relu half), all [128, h, w]. Per edge (a -> b), created on first
use: the correlation pyramid of fmap_a against fmap_b (4 levels, radius 3), the ConvGRU hidden
state (initialised from frame a's ``net``) and the last target (initialised to the induced coords).
Each ``update`` looks the pyramids up at the induced coords, feeds the motion features
[coords - grid, last target - coords] (clamped to +-64) and runs one GRU step, as DROID's factor
graph does: target = coords + delta, weight = sigmoid head, damping eta per unique source frame.
The ``valid`` mask is not an input of the network (DROID ignores it too); the BA applies it.
"""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Optional

import torch

from dgslam.frontend.cells import cell_weighted_mean
from dgslam.frontend.network.checkpoint import load_droid_checkpoint
from dgslam.frontend.network.corr import CorrPyramid
from dgslam.frontend.network.droid_net import DroidNet
from dgslam.frontend.operators.base import FlowRevision, FramePairCache

if TYPE_CHECKING:
    from dgslam.frontend.config import FrontendConfig

Tensor = torch.Tensor

MOTION_CLAMP = 64.0  # 1/8-grid px; DROID clamps the motion features to +-64


def coords_grid(h: int, w: int, device=None, dtype=torch.float32) -> Tensor:
    """[h, w, 2] cell coordinates (x, y)."""
    ys, xs = torch.meshgrid(torch.arange(h, dtype=dtype, device=device), torch.arange(w, dtype=dtype, device=device), indexing="ij")
    return torch.stack([xs, ys], -1)


class DroidUpdate(FramePairCache):
    """:class:`~dgslam.frontend.operators.base.UpdateOperator` running the DROID network.

    Example::

        op = DroidUpdate.from_checkpoint(cfg, "droid.pth", device)
        op.add_frame(0, img0, None); op.add_frame(1, img1, None)
        rev = op.update(ii, jj, coords, valid)  # rev.target/weight [E, h, w, 2], rev.damping [U, h, w]
        op.last_upmask  # [U, 576, h, w] convex-upsampling mask of the last update (rows = rev.damping_frames)
    """

    def __init__(self, cfg: "FrontendConfig", device: torch.device, net: Optional[DroidNet] = None):
        super().__init__()  # _pairs: (a, b) -> a live edge's {corr, hidden, target}
        self.cfg = cfg
        self.device = torch.device(device)
        self.net = (net if net is not None else DroidNet()).to(self.device).eval()
        self.last_upmask: Optional[Tensor] = None

    @classmethod
    def from_checkpoint(cls, cfg: "FrontendConfig", path: str | Path, device: torch.device) -> "DroidUpdate":
        """Load ``droid.pth`` strictly (see :mod:`dgslam.frontend.network.checkpoint`)."""
        return cls(cfg, device, load_droid_checkpoint(path, device))

    # ------------------------------------------------------------------ frames and edges
    @torch.no_grad()
    def add_frame(self, idx: int, image: Tensor, depth: Optional[Tensor]) -> None:
        """Run the encoders on image [3, H, W] RGB in [0, 1] (H, W divisible by 8); depth is unused."""
        if image.dim() != 3 or image.shape[0] != 3:
            raise ValueError(f"frame {idx}: image must be [3, H, W], got {tuple(image.shape)}")
        H, W = image.shape[-2:]
        if H % 8 or W % 8:
            raise ValueError(f"frame {idx}: image size {W}x{H} must be divisible by 8 (crop it)")
        fmap, net, inp = self.net.extract_features(image.detach().float().to(self.device)[None])
        self._frames[idx] = {"fmap": fmap[0], "net": net[0], "inp": inp[0]}

    def retire_edges(self, ii: Tensor, jj: Tensor) -> None:
        """Edges leaving the active graph lose their hidden state, as in DROID-SLAM (a re-added edge starts afresh)."""
        self.drop_edges(ii, jj)

    def state_dict(self) -> dict:
        """Per frame (``frames``: fmap, net, inp) and per live edge (``edges``: [a, b, {corr, hidden, target}] rows)
        what the network computed, and ``last_upmask``; not the network's weights (the operator is built with them)."""
        return {"frames": {idx: dict(f) for idx, f in self._frames.items()},
                "edges": [[a, b, {"corr": st["corr"].state_dict(), "hidden": st["hidden"], "target": st["target"]}]
                          for (a, b), st in self._pairs.items()],
                "last_upmask": self.last_upmask}

    def load_state_dict(self, state: dict) -> None:
        self._frames = {int(idx): dict(f) for idx, f in state["frames"].items()}
        self._pairs = {(int(a), int(b)): {"corr": CorrPyramid.from_state_dict(st["corr"]), "hidden": st["hidden"],
                                          "target": st["target"]} for a, b, st in state["edges"]}
        self.last_upmask = state["last_upmask"]

    def _frame(self, idx: int) -> dict:
        if idx not in self._frames:
            raise KeyError(f"frame {idx} was not added to the update operator (add_frame) or was removed")
        return self._frames[idx]

    def _edge(self, a: int, b: int, coords: Tensor) -> dict:
        st = self._pairs.get((a, b))
        if st is None:
            fa, fb = self._frame(a), self._frame(b)
            st = {
                "corr": CorrPyramid(fa["fmap"][None], fb["fmap"][None], self.net.size.corr_levels, self.net.size.corr_radius),
                "hidden": fa["net"].clone(),
                "target": coords.clone(),
            }
            self._pairs[(a, b)] = st
        return st

    # ------------------------------------------------------------------ the update
    @torch.no_grad()
    def update(self, ii: Tensor, jj: Tensor, coords: Tensor, valid: Tensor) -> FlowRevision:
        """One GRU step on E edges. coords [E, h, w, 2] induced 1/8-grid coords; valid [E, h, w] (unused).

        Returns target [E, h, w, 2] = coords + delta, weight [E, h, w, 2] in [0, 1], damping
        [U, h, w] and damping_frames [U] (sorted unique ii).
        """
        E = ii.numel()
        if coords.dim() != 4 or coords.shape[0] != E or coords.shape[-1] != 2:
            raise ValueError(f"coords must be [E={E}, h, w, 2], got {tuple(coords.shape)}")
        coords = coords.detach().float().to(self.device)
        ia, ja = ii.tolist(), jj.tolist()
        h, w = coords.shape[1:3]
        grid = coords_grid(h, w, self.device)
        # non-finite induced coords (a point behind a camera) would poison the GRU: use the cell itself
        coords = torch.where(torch.isfinite(coords).all(-1, keepdim=True), coords, grid)
        for a in set(ia) | set(ja):
            fh, fw = self._frame(a)["fmap"].shape[-2:]
            if (fh, fw) != (h, w):
                raise ValueError(f"frame {a}: feature grid {(fh, fw)} != coords grid {(h, w)}")
        states = [self._edge(a, b, coords[e]) for e, (a, b) in enumerate(zip(ia, ja))]
        corr = torch.cat([st["corr"](coords[e : e + 1]) for e, st in enumerate(states)], 0)
        hidden = torch.stack([st["hidden"] for st in states])
        inp = torch.stack([self._frames[a]["inp"] for a in ia])
        prev = torch.stack([st["target"] for st in states])
        motion = torch.cat([coords - grid, prev - coords], -1).permute(0, 3, 1, 2).clamp(-MOTION_CLAMP, MOTION_CLAMP)
        ii_d = ii.to(self.device).long()
        hidden, delta, weight, eta, upmask, uniq = self.net.update(hidden, inp, corr, motion, ii_d)
        target = coords + delta
        for e, st in enumerate(states):
            st["hidden"] = hidden[e]
            st["target"] = target[e]
        self.last_upmask = upmask
        return FlowRevision(target=target, weight=weight, damping=eta, damping_frames=uniq)

    @torch.no_grad()
    def mean_flow(self, idx_a: int, idx_b: int, weight: Optional[Tensor] = None) -> float:
        """DROID's motion-filter flow: one update from identity coords with zero motion, mean |delta|, full-res px;
        ``weight [h, w]``: cell weights over ``idx_a``'s grid (None = every cell alike)."""
        fa, fb = self._frame(idx_a), self._frame(idx_b)
        h, w = fa["fmap"].shape[-2:]
        grid = coords_grid(h, w, self.device)[None]
        corr = CorrPyramid(fa["fmap"][None], fb["fmap"][None], self.net.size.corr_levels, self.net.size.corr_radius)(grid)
        _, delta, _ = self.net.update(fa["net"][None], fa["inp"][None], corr)
        return cell_weighted_mean(delta[0].norm(dim=-1), weight) * 8.0
