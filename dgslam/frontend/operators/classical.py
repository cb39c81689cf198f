"""The weight-free flow update operator: OpenCV DIS optical flow instead of DROID's network.

For an edge (a -> b) the dense flow a->b is computed by DIS (``cv2.DISOpticalFlow``),
initialised from the flow the current poses/depths induce, and the flow b->a likewise. Per
pixel of frame a (at the flow resolution, ``flow_scale`` x the working resolution):

* forward-backward consistency ``e_fb = |F_ab(p) + F_ba(p + F_ab(p))|`` -> ``exp(-(e_fb/fb_sigma)^2)``,
  0 where ``p + F_ab(p)`` leaves frame b (occluded or out-of-view pixels fail this check);
* rigid depth consistency where both frames have sensor depth: the depth of b at the flow target
  must follow the rigid model ``z_b = a1 u z_a + a2 v z_a + a3 z_a + a4`` (the third row of any
  rigid motion, intrinsics absorbed), fitted robustly per edge -> ``exp(-(r_rel/depth_sigma)^2)``.

Per 1/8-grid cell (a block of ``B = 8 * flow_scale`` pixels), the correspondence of the cell
centre (full-res coordinate 8k + 3.5) is the intercept of a weighted least-squares affine fit of
the block's flow (exact for locally affine flow, unbiased when some pixels are down-weighted).
The cell's weight is the mean pixel weight, times a photometric factor (mean absolute residual of
the zero-mean block intensities after warping, ``exp(-(r/photo_sigma)^2)``), times a per-axis
texture factor ``S / (S + texture_tau^2)`` from the block's mean squared gradient (a cell with
only horizontal edges constrains y, not x).

Starting from the induced flow means pre-warping frame b along it (smoothed by
``init_smooth_cells``, holes filled from their neighbours) and letting DIS find the residual from
zero; when that pair matches poorly (mean cell weight below ``retry_zero_below``) it is also
flowed from zero motion and the better-matching result kept, so a wrong pose guess cannot hide
the match. Flows are computed once per frame pair and cached at 1/8 resolution (both directions
at once); a pair is recomputed (at most ``max_reflows`` times) when the induced coords move more
than ``reflow_cells`` away from those it was started from.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Optional

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from dgslam.frontend.cells import cell_weighted_mean
from dgslam.frontend.operators.base import FlowRevision, FramePairCache
from dgslam.frontend.operators.classical_ops import (
    blocks,
    block_affine_intercept,
    fill_invalid,
    gauss_weight,
    rigid_depth_fit,
    sample,
    sample_at,
    sample_grid,
    to_gray,
    upsample_cells,
)

if TYPE_CHECKING:
    from dgslam.frontend.config import FrontendConfig

Tensor = torch.Tensor

_PRESETS = {
    "ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
    "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
    "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
}


class ClassicalUpdate(FramePairCache):
    """Weight-free :class:`~dgslam.frontend.operators.base.UpdateOperator` from OpenCV DIS flow.

    Example::

        op = ClassicalUpdate(cfg, torch.device("cpu"))
        op.add_frame(0, img0, depth0); op.add_frame(1, img1, depth1)
        rev = op.update(torch.tensor([0]), torch.tensor([1]), coords, valid)  # rev.target [1, h, w, 2]
    """

    def __init__(self, cfg: "FrontendConfig", device: torch.device):
        super().__init__()  # _pairs: (a, b) -> {target, weight [h,w,2], reflows, start [h,w,2]|None}
        self._frontend_cfg = cfg  # what spawn() builds a sibling from
        self.cfg = cfg.classical
        self.device = torch.device(device)
        c = self.cfg
        B = 8 * c.flow_scale
        if c.flow_scale <= 0 or abs(B - round(B)) > 1e-9 or round(B) < 1:
            raise ValueError(f"frontend.classical.flow_scale must make 8 * flow_scale a positive integer, got {c.flow_scale}")
        mB = 8 * c.motion_filter_scale
        if c.motion_filter_scale <= 0 or abs(mB - round(mB)) > 1e-9 or round(mB) < 1:
            raise ValueError(
                f"frontend.classical.motion_filter_scale must make 8 * scale a positive integer, got {c.motion_filter_scale}"
            )
        if c.preset not in _PRESETS:
            raise ValueError(f"frontend.classical.preset must be one of {sorted(_PRESETS)}, got {c.preset!r}")
        self.B = int(round(B))
        self._dis_of = cv2.DISOpticalFlow_create(_PRESETS[c.preset])

    def spawn(self) -> "ClassicalUpdate":
        """A new operator with this one's config and no frames (:class:`~dgslam.frontend.operators.base.SharesFrames`)."""
        return ClassicalUpdate(self._frontend_cfg, self.device)

    def state_dict(self) -> dict:
        """The cached frames (``frames``: index -> grey levels, gradients, depth) and pair flows (``pairs``: [a, b,
        cells] rows). OpenCV's DIS object is not state: it keeps nothing between calls (no initial flow is given)."""
        return {"frames": {idx: dict(f) for idx, f in self._frames.items()},
                "pairs": [[a, b, dict(p)] for (a, b), p in self._pairs.items()]}

    def load_state_dict(self, state: dict) -> None:
        self._frames = {int(idx): dict(f) for idx, f in state["frames"].items()}
        self._pairs = {(int(a), int(b)): dict(p) for a, b, p in state["pairs"]}

    # ------------------------------------------------------------------ frames
    def add_frame(self, idx: int, image: Tensor, depth: Optional[Tensor]) -> None:
        """Cache frame ``idx``: grayscale (uint8 for DIS, float for residuals), gradients, depth at flow res."""
        if image.dim() != 3 or image.shape[0] != 3:
            raise ValueError(f"frame {idx}: image must be [3, H, W], got {tuple(image.shape)}")
        H, W = image.shape[-2:]
        if H % 8 or W % 8:
            raise ValueError(f"frame {idx}: image size {W}x{H} must be divisible by 8 (crop it)")
        s = self.cfg.flow_scale
        Hs, Ws = int(round(H * s)), int(round(W * s))
        gray = to_gray(image.detach().float().to(self.device))
        mB = int(round(8 * self.cfg.motion_filter_scale))
        gray_mf = gray if mB == 8 else F.interpolate(gray[None, None], size=(H // 8 * mB, W // 8 * mB), mode="area")[0, 0]
        if (Hs, Ws) != (H, W):
            gray = F.interpolate(gray[None, None], size=(Hs, Ws), mode="area")[0, 0]
        gx = F.pad(gray[None, None], (1, 1, 0, 0), mode="replicate")[0, 0]
        gy = F.pad(gray[None, None], (0, 0, 1, 1), mode="replicate")[0, 0]
        gx = (gx[:, 2:] - gx[:, :-2]) * 0.5
        gy = (gy[2:, :] - gy[:-2, :]) * 0.5
        d = None
        if depth is not None:
            if depth.shape[-2:] != (H, W):
                raise ValueError(f"frame {idx}: depth {tuple(depth.shape)} does not match image {H}x{W}")
            d = depth.detach().float().to(self.device)
            if (Hs, Ws) != (H, W):  # nearest: never blend depths across an occlusion edge
                d = F.interpolate(d[None, None], size=(Hs, Ws), mode="nearest")[0, 0]
            d = torch.where(torch.isfinite(d) & (d > 0), d, torch.zeros_like(d))
        self._frames[idx] = {
            "u8": np.ascontiguousarray((gray.cpu().numpy() * 255.0 + 0.5).clip(0, 255).astype(np.uint8)),
            "u8_mf": np.ascontiguousarray((gray_mf.cpu().numpy() * 255.0 + 0.5).clip(0, 255).astype(np.uint8)),
            "gray": gray,
            "grad2": torch.stack([gx * gx, gy * gy]),
            "depth": d,
            "shape": (H, W),
        }

    def adopt_frame(self, idx: int, other: "ClassicalUpdate") -> None:
        """Use ``other``'s cached frame ``idx`` (its tensors are never modified, so they are shared, not copied)."""
        self._frames[idx] = other._frame(idx)

    def retire_edges(self, ii: Tensor, jj: Tensor) -> None:
        """Edges leaving the active graph: with ``keep_retired`` their cached flows stay (until a frame of theirs
        is removed), so a pair proposed again is not flowed again unless it is stale (``reflow_cells``); the flow
        of a pair depends only on its two images and the start it was computed from, not on the edge's age."""
        if not self.cfg.keep_retired:
            self.drop_edges(ii, jj)

    def _frame(self, idx: int) -> dict:
        if idx not in self._frames:
            raise KeyError(f"frame {idx} was not added to the update operator (add_frame) or was removed")
        return self._frames[idx]

    # ------------------------------------------------------------------ flow
    def _flow(self, a: np.ndarray, b: np.ndarray, init: Optional[np.ndarray]) -> np.ndarray:
        """DIS flow a -> b [Hs, Ws, 2] (flow-res px), starting from ``init`` [Hs, Ws, 2] when given.

        The start is applied by pre-warping: b is resampled along ``init`` (b_w(p) = b(p + init(p))),
        DIS finds the residual r from a to b_w from scratch (its coarse-to-fine search then only has
        to cover the error of the induced flow), and the flows compose: F(p) = r(p) + init(p + r(p)).
        """
        if init is None:
            return self._dis_of.calc(a, b, None)
        init = np.ascontiguousarray(init, dtype=np.float32)
        Hs, Ws = a.shape
        gx, gy = np.meshgrid(np.arange(Ws, dtype=np.float32), np.arange(Hs, dtype=np.float32))
        bw = cv2.remap(b, gx + init[..., 0], gy + init[..., 1], cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
        r = self._dis_of.calc(a, bw, None)
        back = cv2.remap(init, gx + r[..., 0], gy + r[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return r + back

    def mean_flow(self, idx_a: int, idx_b: int, weight: Optional[Tensor] = None) -> float:
        """Mean DIS flow magnitude from ``idx_a`` to ``idx_b`` in working-resolution pixels (zero init); ``weight
        [H/8, W/8]``: cell weights over ``idx_a``'s grid (None = every pixel alike)."""
        fa, fb = self._frame(idx_a), self._frame(idx_b)
        flow = self._flow(fa["u8_mf"], fb["u8_mf"], None)
        mag = torch.from_numpy(np.linalg.norm(flow, axis=-1))
        return cell_weighted_mean(mag, weight) / self.cfg.motion_filter_scale

    def _init_flow(self, coords: Tensor, valid: Tensor) -> np.ndarray:
        """Induced cell coords [h, w, 2] (+ valid [h, w]) -> flow-res pixel flow [Hs, Ws, 2] for DIS."""
        h, w = coords.shape[:2]
        ys, xs = torch.meshgrid(
            torch.arange(h, dtype=coords.dtype, device=coords.device),
            torch.arange(w, dtype=coords.dtype, device=coords.device),
            indexing="ij",
        )
        flow = (coords - torch.stack([xs, ys], -1)) * self.B  # [h, w, 2] flow-res pixels
        ok = valid & torch.isfinite(flow).all(-1)
        flow = fill_invalid(torch.where(ok[..., None], flow, torch.zeros_like(flow)), ok)
        # a wild induced flow (bad depth) only hurts DIS: clamp to the image size
        flow = flow.clamp(-self.B * max(h, w), self.B * max(h, w))
        sig = self.cfg.init_smooth_cells
        if sig > 0:  # a torn pre-warp (per-cell depth noise) would hide the image from DIS
            k = int(2 * round(2.5 * sig) + 1)
            flow = torch.from_numpy(
                cv2.GaussianBlur(flow.float().cpu().numpy(), (k, k), sig, borderType=cv2.BORDER_REPLICATE)
            ).to(coords.device)
        return upsample_cells(flow.permute(2, 0, 1).float(), self.B).permute(1, 2, 0).cpu().numpy()

    def _cells(self, a: int, b: int, f_ab: Tensor, f_ba: Tensor) -> dict:
        """Cell targets/weights of a -> b from the pixel flows f_ab, f_ba [2, Hs, Ws] (flow-res px)."""
        c = self.cfg
        B = self.B
        fa, fb = self._frames[a], self._frames[b]
        _, Hs, Ws = f_ab.shape
        ys, xs = torch.meshgrid(
            torch.arange(Hs, dtype=f_ab.dtype, device=f_ab.device),
            torch.arange(Ws, dtype=f_ab.dtype, device=f_ab.device),
            indexing="ij",
        )
        tx, ty = xs + f_ab[0], ys + f_ab[1]
        inb = (tx >= 0) & (tx <= Ws - 1) & (ty >= 0) & (ty <= Hs - 1)
        grid = sample_grid(tx, ty, Hs, Ws)  # the points a -> b, for every image of b sampled there
        back = sample_at(f_ba, grid, (Hs, Ws))  # [2, Hs, Ws]
        s_fb = f_ab + back
        # (not .norm(dim=0): torch's reduction over the outer axis of [2, Hs, Ws] took half of this function's time)
        e_fb = torch.sqrt(s_fb[0] * s_fb[0] + s_fb[1] * s_fb[1]) / c.flow_scale  # working-res pixels
        w_pix = gauss_weight(e_fb, c.fb_sigma) * inb

        if c.depth_sigma > 0 and fa["depth"] is not None and fb["depth"] is not None:
            za = fa["depth"]
            zb = sample_at(fb["depth"][None], grid, (Hs, Ws), mode="nearest")[0]
            has = (za > 0) & (zb > 0) & inb
            fit_px = has & (w_pix > 0.5)
            stride = max(1, int((fit_px.sum().item() / c.depth_fit_points) ** 0.5))  # deterministic subsample
            if stride > 1:
                sub = torch.zeros_like(fit_px)
                sub[::stride, ::stride] = True
                fit_px = fit_px & sub
            un, vn = xs / Ws * 2 - 1, ys / Hs * 2 - 1
            coef = rigid_depth_fit(un[fit_px], vn[fit_px], za[fit_px], zb[fit_px], c.depth_fit_iters, c.depth_sigma)
            if coef is not None:
                pred = coef[0] * un * za + coef[1] * vn * za + coef[2] * za + coef[3]
                r = (pred - zb).abs() / zb.clamp_min(1e-6)
                w_d = gauss_weight(r, c.depth_sigma)
                w_pix = w_pix * torch.where(has, w_d, torch.ones_like(w_d))

        target_px = block_affine_intercept(f_ab, w_pix, B, c.affine_ridge)  # [h, w, 2] flow-res px
        h, w = Hs // B, Ws // B
        cy, cx = torch.meshgrid(
            torch.arange(h, dtype=f_ab.dtype, device=f_ab.device),
            torch.arange(w, dtype=f_ab.dtype, device=f_ab.device),
            indexing="ij",
        )
        target = torch.stack([cx, cy], -1) + target_px / B

        wb = blocks(w_pix, B)  # [h, w, BB]
        sw = wb.sum(-1).clamp_min(1e-12)
        cell_w = wb.mean(-1)
        # photometric: zero-mean block intensities of a vs b warped, weighted mean abs residual
        ia = blocks(fa["gray"], B)
        ib = blocks(sample_at(fb["gray"][None], grid, (Hs, Ws))[0], B)
        ia = ia - (wb * ia).sum(-1, keepdim=True) / sw[..., None]
        ib = ib - (wb * ib).sum(-1, keepdim=True) / sw[..., None]
        r_ph = (wb * (ia - ib).abs()).sum(-1) / sw
        cell_w = cell_w * gauss_weight(r_ph, c.photo_sigma)
        # per-axis texture: mean squared gradient (x constrains x, y constrains y)
        s2 = blocks(fa["grad2"], B).mean(-1).permute(1, 2, 0)  # [h, w, 2]
        tau2 = c.texture_tau**2
        weight = cell_w[..., None] * (s2 / (s2 + tau2) if tau2 > 0 else torch.ones_like(s2))
        return {"target": target.float(), "weight": weight.clamp(0.0, 1.0).float()}

    def _compute_pair(
        self,
        a: int,
        b: int,
        init_ab: Optional[np.ndarray],
        init_ba: Optional[np.ndarray],
        reflows: int,
        start_ab: Optional[Tensor],
        start_ba: Optional[Tensor],
    ) -> None:
        """Flows a->b and b->a (from the pixel inits, flow-res px) -> cached cells of both directions.

        start_*: the 1/8-grid induced coords the inits came from (kept for the staleness test)."""
        fa, fb = self._frame(a), self._frame(b)
        if fa["shape"] != fb["shape"]:
            raise ValueError(f"frames {a} and {b} differ in size: {fa['shape']} vs {fb['shape']}")
        t_ab, t_ba = self._flows(a, b, init_ab, init_ba)
        c_ab, c_ba = self._cells(a, b, t_ab, t_ba), self._cells(b, a, t_ba, t_ab)
        score = 0.5 * float(c_ab["weight"].mean() + c_ba["weight"].mean())
        if init_ab is not None and score < self.cfg.retry_zero_below:
            # a poor start (a wrong pose guess) can hide the match that DIS finds from zero motion
            z_ab, z_ba = self._flows(a, b, None, None)
            d_ab, d_ba = self._cells(a, b, z_ab, z_ba), self._cells(b, a, z_ba, z_ab)
            if 0.5 * float(d_ab["weight"].mean() + d_ba["weight"].mean()) > score:
                c_ab, c_ba = d_ab, d_ba
        self._pairs[(a, b)] = {**c_ab, "reflows": reflows, "start": start_ab}
        if (b, a) not in self._pairs or reflows > 0 or start_ba is not None:
            self._pairs[(b, a)] = {**c_ba, "reflows": reflows, "start": start_ba}

    def _flows(self, a: int, b: int, init_ab: Optional[np.ndarray], init_ba: Optional[np.ndarray]) -> tuple[Tensor, Tensor]:
        """Pixel flows a->b and b->a, each [2, Hs, Ws] (flow-res px) on the operator's device."""
        fa, fb = self._frames[a], self._frames[b]
        f_ab = self._flow(fa["u8"], fb["u8"], init_ab)
        if init_ba is None and init_ab is not None:  # backward start: the forward flow, negated, at its target
            t = torch.from_numpy(f_ab).permute(2, 0, 1).to(self.device)
            Hs, Ws = t.shape[1:]
            ys, xs = torch.meshgrid(torch.arange(Hs, device=self.device), torch.arange(Ws, device=self.device), indexing="ij")
            back = -sample(t, torch.stack([xs - t[0], ys - t[1]], -1))
            init_ba = back.permute(1, 2, 0).cpu().numpy()
        f_ba = self._flow(fb["u8"], fa["u8"], init_ba)
        return torch.from_numpy(f_ab).permute(2, 0, 1).to(self.device), torch.from_numpy(f_ba).permute(2, 0, 1).to(self.device)

    def _stale(self, cached: dict, coords: Tensor, valid: Tensor) -> bool:
        """Recompute a cached pair? When the induced coords moved more than ``reflow_cells`` (median
        over valid cells) from those the flow was started from (or, for a pair computed as the reverse
        of another edge, from its confident targets), at most ``max_reflows`` times."""
        if not self.cfg.init_from_poses or cached["reflows"] >= self.cfg.max_reflows:
            return False
        finite = torch.isfinite(coords).all(-1)
        if cached["start"] is not None:
            ref = cached["start"]
            sel = valid & finite & torch.isfinite(ref).all(-1)
        else:
            sel = (cached["weight"].min(-1).values > 0.5) & valid & finite
            ref = cached["target"]
        if not bool(sel.any()):
            return False
        return float((coords[sel] - ref[sel]).norm(dim=-1).median()) > self.cfg.reflow_cells

    def update(self, ii: Tensor, jj: Tensor, coords: Tensor, valid: Tensor) -> FlowRevision:
        """Flow revision of E edges; see :meth:`dgslam.frontend.operators.base.UpdateOperator.update`.

        ii, jj: [E] long; coords: [E, h, w, 2] induced 1/8-grid coords; valid: [E, h, w] bool.
        Returns target [E, h, w, 2] and weight [E, h, w, 2] in [0, 1] (damping None).
        """
        E = ii.numel()
        if coords.dim() != 4 or coords.shape[0] != E or coords.shape[-1] != 2:
            raise ValueError(f"coords must be [E={E}, h, w, 2], got {tuple(coords.shape)}")
        ia, ja = ii.tolist(), jj.tolist()
        index = {(a, b): e for e, (a, b) in enumerate(zip(ia, ja))}
        coords = coords.detach().to(self.device)
        valid = valid.detach().to(self.device).bool()
        for e, (a, b) in enumerate(zip(ia, ja)):
            H, W = self._frame(a)["shape"]
            if coords.shape[1:3] != (H // 8, W // 8):
                raise ValueError(f"edge {a}->{b}: coords grid {tuple(coords.shape[1:3])} != 1/8 grid {(H // 8, W // 8)}")
            cached = self._pairs.get((a, b))
            if cached is not None and not self._stale(cached, coords[e], valid[e]):
                continue
            r = index.get((b, a))
            start_ab = coords[e] if self.cfg.init_from_poses else None
            start_ba = coords[r] if (r is not None and self.cfg.init_from_poses) else None
            init_ab = self._init_flow(coords[e], valid[e]) if start_ab is not None else None
            init_ba = self._init_flow(coords[r], valid[r]) if start_ba is not None else None
            reflows = 0 if cached is None else cached["reflows"] + 1
            self._compute_pair(a, b, init_ab, init_ba, reflows, start_ab, start_ba)
        target = torch.stack([self._pairs[(a, b)]["target"] for a, b in zip(ia, ja)])
        weight = torch.stack([self._pairs[(a, b)]["weight"] for a, b in zip(ia, ja)])
        return FlowRevision(target=target, weight=weight)
