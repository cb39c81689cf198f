"""Accuracy of an update operator's correspondences against ground-truth poses and sensor depth.

For a frame pair (i, j) of an RGB-D sequence with ground-truth camera-to-world poses, the true
correspondence of 1/8-grid cell k of frame i is the projection into j of the cell centre
(full-res 8k + 3.5) back-projected with the median sensor depth of the cell's 8 x 8 block. Cells
whose block has too little depth or a depth spread (occlusion edge) are left out. The operator is
asked for the pair with induced coords from either the identity motion (``init="zero"``, what a
new frame sees without a motion model) or the ground truth (``init="gt"``, what it sees after BA
converged). Errors are end-point errors in working-resolution pixels.

With ground-truth dynamic masks (the synthetic benchmark's ``dynamic_mask/``), a cell whose 8 x 8 block of frame i
has any moving-object pixel is a dynamic cell: its true correspondence is not the camera's, so it is left out of the
EPE statistics and scored by the confidence the operator gives it instead (``weight_dynamic``, ``trusted_dynamic``:
what the front end's BA would take from moving objects).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Literal, Optional, Sequence

import numpy as np
import torch

from dgslam.geometry.camera import Intrinsics

Tensor = torch.Tensor


def spread_pairs(n: int, gaps: Sequence[int], per_gap: int, valid: np.ndarray) -> list[tuple[int, int]]:
    """Frame pairs (i, i + gap) for each gap, ``per_gap`` starts spread evenly over ``n`` frames.

    Starts are ``linspace(0, n - 1 - gap, per_gap)`` rounded (so they may repeat when ``n`` is small);
    a pair is kept when both frames have ground truth (``valid [n]`` bool). A gap of ``n`` or more gives no pairs.
    """
    pairs: list[tuple[int, int]] = []
    for g in gaps:
        if n - 1 - g < 0:
            continue
        starts = np.linspace(0, n - 1 - g, per_gap).round().astype(int)
        pairs += [(int(i), int(i + g)) for i in starts if valid[i] and valid[i + g]]
    return pairs


def cell_ground_truth(
    depth: Tensor, intr: Intrinsics, T_ji: Tensor, min_valid: float = 0.75, max_spread: float = 0.05
) -> tuple[Tensor, Tensor]:
    """True 1/8-grid correspondences of frame i's cells in frame j.

    depth [H, W] metres of frame i (0 invalid); intr full-res intrinsics; T_ji [4, 4] maps frame-i
    camera points to frame j. Returns (coords [h, w, 2], ok [h, w] bool): ok where the block has at
    least ``min_valid`` of its pixels with depth, a relative depth spread (p90 - p10) / median of at
    most ``max_spread``, and the point lands in front of camera j.
    """
    H, W = depth.shape
    h, w = H // 8, W // 8
    blk = depth[: h * 8, : w * 8].reshape(h, 8, w, 8).permute(0, 2, 1, 3).reshape(h, w, 64).double()
    has = blk > 0
    frac = has.float().mean(-1)
    big = torch.where(has, blk, torch.full_like(blk, float("nan")))
    med = big.nanmedian(-1).values
    q = torch.nanquantile(big, torch.tensor([0.1, 0.9], dtype=big.dtype), dim=-1)
    spread = (q[1] - q[0]) / med
    ky, kx = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    u, v = 8 * kx + 3.5, 8 * ky + 3.5
    X = torch.stack([(u - intr.cx) / intr.fx * med, (v - intr.cy) / intr.fy * med, med], -1)
    T = T_ji.double()
    Y = X @ T[:3, :3].T + T[:3, 3]
    z = Y[..., 2]
    pu = intr.fx * Y[..., 0] / z + intr.cx
    pv = intr.fy * Y[..., 1] / z + intr.cy
    coords = torch.stack([(pu - 3.5) / 8, (pv - 3.5) / 8], -1)
    ok = (frac >= min_valid) & (spread <= max_spread) & (z > 0.1) & torch.isfinite(coords).all(-1)
    return coords.float(), ok


def patch_residual(gray_i: Tensor, gray_j: Tensor, target: Tensor) -> Tensor:
    """Zero-mean L1 residual [h, w] between each 8 x 8 block of gray_i [H, W] and the 8 x 8 patch of
    gray_j around the cell's target [h, w, 2] (1/8-grid coords; the patch translated, bilinear)."""
    H, W = gray_i.shape
    h, w = target.shape[:2]
    d = torch.arange(8, dtype=torch.float32) - 3.5
    dy, dx = torch.meshgrid(d, d, indexing="ij")
    cx = 8 * target[..., 0] + 3.5
    cy = 8 * target[..., 1] + 3.5
    px = cx[..., None] + dx.reshape(-1)  # [h, w, 64]
    py = cy[..., None] + dy.reshape(-1)
    grid = torch.stack([(px + 0.5) * 2 / W - 1, (py + 0.5) * 2 / H - 1], -1).reshape(1, h, w * 64, 2)
    pj = torch.nn.functional.grid_sample(gray_j[None, None], grid, align_corners=False, padding_mode="border")
    pj = pj.reshape(h, w, 64)
    pi = gray_i[: h * 8, : w * 8].reshape(h, 8, w, 8).permute(0, 2, 1, 3).reshape(h, w, 64)
    pi = pi - pi.mean(-1, keepdim=True)
    pj = pj - pj.mean(-1, keepdim=True)
    return (pi - pj).abs().mean(-1)


@dataclass
class FlowAccuracy:
    """Summary over the evaluated cells (EPE in working-res pixels)."""

    pairs: int  # frame pairs evaluated
    cells: int  # cells with a ground-truth correspondence (in view of both frames)
    coverage: float  # fraction of those with weight > 0.5 (both axes)
    epe_median: float  # median EPE of the trusted (weight > 0.5) cells
    epe_mean: float  # mean EPE of the trusted cells
    epe_p90: float  # 90th percentile EPE of the trusted cells
    outliers: float  # fraction of trusted cells with EPE > 3 px
    epe_untrusted_median: float  # median EPE of the cells with weight <= 0.5 (nan if none)
    epe_weighted: float  # weight-weighted mean EPE over all cells
    init_epe_median: float  # median EPE of the induced coords the operator started from
    photo_flow: float  # mean zero-mean 8x8 patch residual (grey levels, 0..255) at the operator's trusted targets
    photo_gt: float  # the same at the ground-truth correspondences of those cells (lower = the better correspondence)
    seconds_per_pair: float  # wall time per pair (both directions), excluding add_frame
    weight_static: float = float("nan")  # mean confidence (min over both axes) of the static cells scored above
    dynamic_cells: int = 0  # cells on moving objects (with ``dynamic`` masks; left out of everything above)
    weight_dynamic: float = float("nan")  # mean confidence of the dynamic cells (nan without masks or such cells)
    trusted_dynamic: float = float("nan")  # fraction of the dynamic cells with weight > 0.5


def evaluate_pairs(
    op,
    frames: list,
    poses_c2w: np.ndarray,
    intr: Intrinsics,
    pairs: list[tuple[int, int]],
    init: Literal["zero", "gt"],
    on_pair: Optional[Callable[[int, int], None]] = None,
    dynamic: Optional[dict] = None,
    steps: int = 1,
) -> FlowAccuracy:
    """Run ``op`` (an UpdateOperator) on ``pairs`` of ``frames`` (dgslam Frame records) and score it.

    poses_c2w [N, 4, 4] ground truth of the frames (evaluation only); intr their intrinsics.
    Each pair is asked as the two edges (i->j, j->i) of one update call on a fresh cache.
    ``on_pair(done, total)``, if given, is called after each pair (for a progress bar).
    ``dynamic``: frame index -> ``[H, W]`` bool ground-truth mask of moving objects (module docstring), or None.
    ``steps``: update calls per pair on the same induced coords (a recurrent operator's iterations without the BA in
    between: its hidden state and last target carry the estimate, as in the front end's rounds when the poses do not
    move); 1 = one call. Feeding the previous target back as the induced coords instead would count a DROID-style
    operator's correction twice (its target is ``coords + delta``): measured, the error then grows with every step.
    """
    errs, wts, trusted, init_errs, ph_flow, ph_gt, dyn_w = [], [], [], [], [], [], []
    seconds = 0.0
    for done, (i, j) in enumerate(pairs, 1):
        for k in (i, j):
            fr = frames[k]
            op.add_frame(k, torch.from_numpy(fr.rgb).permute(2, 0, 1).float(), torch.from_numpy(fr.depth).float())
        Ti, Tj = torch.from_numpy(poses_c2w[i]), torch.from_numpy(poses_c2w[j])
        gts, oks, inits, valids, dyns = [], [], [], [], []
        for a, b, Ta, Tb in ((i, j, Ti, Tj), (j, i, Tj, Ti)):
            c, ok = cell_ground_truth(torch.from_numpy(frames[a].depth), intr, torch.linalg.inv(Tb) @ Ta)
            h, w = c.shape[:2]
            if dynamic is not None:
                moving = _dynamic_cells(dynamic[a], h, w)
                dyns.append(ok & moving)
                ok = ok & ~moving
            ky, kx = torch.meshgrid(torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32), indexing="ij")
            grid = torch.stack([kx, ky], -1)
            inside = (c[..., 0] > -0.5) & (c[..., 0] < w - 0.5) & (c[..., 1] > -0.5) & (c[..., 1] < h - 0.5)
            gts.append(c)
            oks.append(ok & inside)
            inits.append(grid if init == "zero" else torch.where(ok[..., None], c, grid))
            valids.append(torch.ones_like(ok) if init == "zero" else ok)
        coords = torch.stack(inits)
        valid = torch.stack(valids)
        t0 = time.perf_counter()
        rev = op.update(torch.tensor([i, j]), torch.tensor([j, i]), coords, valid)
        for _ in range(steps - 1):
            rev = op.update(torch.tensor([i, j]), torch.tensor([j, i]), coords, valid)
        seconds += time.perf_counter() - t0
        grays = {k: torch.from_numpy(frames[k].rgb).float() @ torch.tensor([0.299, 0.587, 0.114]) * 255.0 for k in (i, j)}
        for e, (a, b) in enumerate(((i, j), (j, i))):
            ok = oks[e]
            tr = ok & (rev.weight[e].min(-1).values > 0.5)
            ph_flow.append(patch_residual(grays[a], grays[b], rev.target[e])[tr])
            ph_gt.append(patch_residual(grays[a], grays[b], gts[e])[tr])
            err = 8.0 * (rev.target[e] - gts[e]).norm(dim=-1)[ok]
            wgt = rev.weight[e].min(-1).values[ok]
            errs.append(err)
            wts.append(wgt)
            trusted.append(wgt > 0.5)
            init_errs.append(8.0 * (coords[e] - gts[e]).norm(dim=-1)[ok])
            if dyns:
                dyn_w.append(rev.weight[e].min(-1).values[dyns[e]])
        for k in (i, j):
            op.remove_frame(k)
        if on_pair is not None:
            on_pair(done, len(pairs))
    err = torch.cat(errs)
    wgt = torch.cat(wts)
    tr = torch.cat(trusted)
    et, eu = err[tr], err[~tr]
    nan = float("nan")
    dw = torch.cat(dyn_w) if dyn_w else torch.zeros(0)
    return FlowAccuracy(
        pairs=len(pairs),
        cells=int(err.numel()),
        coverage=float(tr.float().mean()) if err.numel() else nan,
        epe_median=float(et.median()) if et.numel() else nan,
        epe_mean=float(et.mean()) if et.numel() else nan,
        epe_p90=float(et.quantile(0.9)) if et.numel() else nan,
        outliers=float((et > 3.0).float().mean()) if et.numel() else nan,
        epe_untrusted_median=float(eu.median()) if eu.numel() else nan,
        epe_weighted=float((wgt * err).sum() / wgt.sum().clamp_min(1e-9)),
        init_epe_median=float(torch.cat(init_errs).median()),
        photo_flow=float(torch.cat(ph_flow).mean()) if et.numel() else nan,
        photo_gt=float(torch.cat(ph_gt).mean()) if et.numel() else nan,
        seconds_per_pair=seconds / max(1, len(pairs)),
        weight_static=float(wgt.mean()) if wgt.numel() else nan,
        dynamic_cells=int(dw.numel()),
        weight_dynamic=float(dw.mean()) if dw.numel() else nan,
        trusted_dynamic=float((dw > 0.5).float().mean()) if dw.numel() else nan,
    )


def _dynamic_cells(mask: np.ndarray, h: int, w: int) -> Tensor:
    """``[H, W]`` bool moving-object mask -> ``[h, w]`` bool: the cell's 8 x 8 block has any such pixel."""
    m = torch.as_tensor(np.asarray(mask, bool))[: h * 8, : w * 8]
    return m.reshape(h, 8, w, 8).any(3).any(1)
