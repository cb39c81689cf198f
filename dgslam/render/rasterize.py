"""2D Gaussian rasterizer: per-Gaussian 2D parameters -> colour, depth sum and accumulated opacity.

The math follows the shared render spec exactly (see ``dgslam/render/projection.py`` for the 3D->2D half):

- ``power = -0.5 * (a dx^2 + 2 b dx dy + c dy^2)`` with ``(dx, dy) = pixel - mean2d``, pixel centres at integers;
- ``alpha = min(0.99, o * exp(power))``; a pair is skipped when ``power > 0`` or ``alpha < 1/255``, or when the
  pixel lies outside the square of half-size ``radius`` around the mean (``|dx| <= r and |dy| <= r`` touches);
- front-to-back compositing in ascending depth (ties by Gaussian index); ``next_T = T (1 - alpha)``; if
  ``next_T < 1e-4`` compositing stops and that Gaussian is NOT composited;
- ``color = sum c alpha T + T_final * background``, ``depth_sum = sum z alpha T``, ``alpha = 1 - T_final``.

Backends:

- ``"torch"``: pure torch, any device, float32 or float64. Gaussians are binned to 16x16 pixel tiles, tiles are
  processed in chunks of bounded size (``[tiles, 256, K]`` pair tensors) and every chunk is wrapped in activation
  checkpointing, so peak memory is bounded by the chunk size in forward *and* backward. This is the reference.
- ``"cpu"``: the compiled C++/OpenMP kernel (:mod:`dgslam.render.cpu_kernel`) with a hand-written backward, float32.
  Falls back to ``"torch"`` with one warning if the kernel cannot be built.
"""
from __future__ import annotations

import torch
from torch.utils.checkpoint import checkpoint

from dgslam.render import cpu_kernel

Tensor = torch.Tensor

TILE = 16  # pixels per tile side (both backends bin Gaussians to 16x16 tiles)
ALPHA_MIN = 1.0 / 255.0  # pairs with alpha below this are skipped
ALPHA_MAX = 0.99  # alpha clamp
T_MIN = 1e-4  # compositing stops before transmittance would fall below this
DEFAULT_CHUNK_ELEMS = 1 << 21  # torch backend: max pixel-Gaussian pairs held per chunk (bounds memory)

BACKENDS = ("torch", "cpu")


def rasterize(
    means2d: Tensor,
    conics: Tensor,
    colors: Tensor,
    opacities: Tensor,
    depths: Tensor,
    radii: Tensor,
    width: int,
    height: int,
    background: Tensor,
    backend: str = "torch",
    chunk_elems: int = DEFAULT_CHUNK_ELEMS,
) -> tuple[Tensor, Tensor, Tensor]:
    """Alpha-composite 2D Gaussians into an image.

    Args:
        means2d: ``[N, 2]`` pixel coordinates (u, v) of the centres (pixel centres at integers).
        conics: ``[N, 3]`` inverse 2D covariance as (a, b, c), 1/pixels^2.
        colors: ``[N, 3]`` RGB.
        opacities: ``[N]`` opacity in [0, 1] (already activated).
        depths: ``[N]`` camera z in metres (sort key, and what ``depth_sum`` accumulates).
        radii: ``[N]`` int32 pixel radius of the touched square; ``0`` means culled (ignored).
        width, height: image size in pixels.
        background: ``[3]`` RGB behind the Gaussians.
        backend: ``"torch"`` (reference, any device, float32/float64) or ``"cpu"`` (compiled kernel, float32).
        chunk_elems: torch backend only: maximum pixel-Gaussian pairs per chunk (memory bound).

    Returns:
        ``(color [3, H, W], depth_sum [H, W], alpha [H, W])``; ``alpha = 1 - T_final`` is the accumulated
        opacity, ``depth_sum = sum z alpha_i T_i`` (the facade divides by ``alpha`` for expected depth).
        Differentiable w.r.t. means2d, conics, colors, opacities, depths and background.

    Example:
        >>> color, depth_sum, acc = rasterize(m, q, c, o, z, r, 320, 240, torch.zeros(3), backend="cpu")
    """
    _check_inputs(means2d, conics, colors, opacities, depths, radii, width, height, background)
    if backend == "torch":
        return rasterize_torch(
            means2d, conics, colors, opacities, depths, radii, width, height, background, chunk_elems=chunk_elems
        )
    if backend == "cpu":
        if cpu_kernel.cpu_kernel_available():
            return cpu_kernel.rasterize_cpu(
                means2d, conics, colors, opacities, depths, radii, width, height, background
            )
        # cpu_kernel_available() has already warned once about why; use the reference instead.
        return rasterize_torch(
            means2d, conics, colors, opacities, depths, radii, width, height, background, chunk_elems=chunk_elems
        )
    raise ValueError(f"rasterize: unknown backend {backend!r}; expected one of {BACKENDS}")


def _check_inputs(means2d, conics, colors, opacities, depths, radii, width, height, background) -> None:
    n = means2d.shape[0] if means2d.dim() == 2 else -1
    expect = {
        "means2d": (means2d, (n, 2)),
        "conics": (conics, (n, 3)),
        "colors": (colors, (n, 3)),
        "opacities": (opacities, (n,)),
        "depths": (depths, (n,)),
        "radii": (radii, (n,)),
        "background": (background, (3,)),
    }
    for name, (t, shape) in expect.items():
        if not isinstance(t, Tensor) or tuple(t.shape) != shape:
            got = tuple(t.shape) if isinstance(t, Tensor) else type(t).__name__
            raise ValueError(f"rasterize: {name} must have shape {list(shape)} (N = {n}), got {got}")
    if radii.dtype not in (torch.int32, torch.int64):
        raise ValueError(f"rasterize: radii must be an integer tensor (int32), got {radii.dtype}")
    if int(width) <= 0 or int(height) <= 0:
        raise ValueError(f"rasterize: image size must be positive, got width={width} height={height}")


# --------------------------------------------------------------------------------------------------------------
# Binning (shared by the torch backend; the C++ kernel does the same in C++)
# --------------------------------------------------------------------------------------------------------------


def _tile_ranges(means2d: Tensor, radii: Tensor, width: int, height: int):
    """Conservative tile range of every Gaussian's square (exact per-pixel test happens in compositing).

    Returns ``(tx0, tx1, ty0, ty1)`` int64 ``[N]`` inclusive tile bounds; empty (tx0 > tx1 or ty0 > ty1) when the
    Gaussian is culled or its square misses the image.
    """
    r = radii.to(means2d.dtype)
    m = means2d.detach()
    # Pixels touched satisfy |u - mx| <= r; floor/ceil make the range a superset of those (never smaller).
    u0 = torch.floor(m[:, 0] - r).clamp(min=0).to(torch.int64)
    u1 = torch.ceil(m[:, 0] + r).clamp(max=width - 1).to(torch.int64)
    v0 = torch.floor(m[:, 1] - r).clamp(min=0).to(torch.int64)
    v1 = torch.ceil(m[:, 1] + r).clamp(max=height - 1).to(torch.int64)
    finite = torch.isfinite(m).all(dim=1)
    live = (radii > 0) & finite & (u0 <= u1) & (v0 <= v1)
    big = torch.full_like(u0, 1)
    tx0 = torch.where(live, u0 // TILE, big)
    tx1 = torch.where(live, u1 // TILE, big - 1)
    ty0 = torch.where(live, v0 // TILE, big)
    ty1 = torch.where(live, v1 // TILE, big - 1)
    return tx0, tx1, ty0, ty1


def bin_gaussians(means2d: Tensor, depths: Tensor, radii: Tensor, width: int, height: int):
    """Sorted per-tile Gaussian lists.

    Returns:
        ``gauss_ids [P]`` int64: Gaussian indices of all (tile, Gaussian) pairs, grouped by tile in row-major tile
        order, each tile's list sorted by ascending depth with ties by Gaussian index;
        ``tile_counts [n_tiles]`` int64 list lengths; ``(tiles_x, tiles_y)``.
    """
    device = means2d.device
    tiles_x, tiles_y = (width + TILE - 1) // TILE, (height + TILE - 1) // TILE
    n = means2d.shape[0]
    tx0, tx1, ty0, ty1 = _tile_ranges(means2d, radii, width, height)
    nx = (tx1 - tx0 + 1).clamp(min=0)
    ny = (ty1 - ty0 + 1).clamp(min=0)
    cnt = nx * ny
    total = int(cnt.sum())
    n_tiles = tiles_x * tiles_y
    if total == 0:
        return torch.zeros(0, dtype=torch.int64, device=device), torch.zeros(n_tiles, dtype=torch.int64, device=device), (tiles_x, tiles_y)
    # Depth rank with ties by index: a stable sort of depths keeps equal depths in index order.
    order = torch.sort(depths.detach(), stable=True).indices
    rank = torch.empty_like(order)
    rank[order] = torch.arange(n, device=device)
    gid = torch.repeat_interleave(torch.arange(n, device=device), cnt)
    start = torch.cumsum(cnt, 0) - cnt
    local = torch.arange(total, device=device) - start[gid]
    tx = tx0[gid] + local % nx[gid]
    ty = ty0[gid] + local // nx[gid]
    tile = ty * tiles_x + tx
    key = tile * n + rank[gid]
    srt = torch.sort(key).indices
    gauss_ids = gid[srt]
    tile_counts = torch.bincount(tile, minlength=n_tiles)
    return gauss_ids, tile_counts, (tiles_x, tiles_y)


# --------------------------------------------------------------------------------------------------------------
# Torch backend
# --------------------------------------------------------------------------------------------------------------


def _composite_chunk(pix: Tensor, params: Tensor, background: Tensor):
    """Composite one chunk of tiles.

    Args:
        pix: ``[C, 256, 2]`` pixel coordinates of the tiles' pixels.
        params: ``[C, K, 11]`` per-slot Gaussian parameters
            (mx, my, a, b, c, opacity, r, g, b, depth, radius); padding slots have opacity 0 and radius -1.
        background: ``[3]``.
    Returns ``[C, 256, 5]``: (r, g, b, depth_sum, alpha).
    """
    mx, my, ca, cb, cc, op = (params[:, None, :, i] for i in range(6))
    col = params[..., 6:9]
    dep = params[:, None, :, 9]
    rad = params[:, None, :, 10]
    dx = pix[:, :, 0:1] - mx  # [C, P, K]
    dy = pix[:, :, 1:2] - my
    power = -0.5 * (ca * dx * dx + cc * dy * dy) - cb * dx * dy
    alpha = torch.clamp(op * torch.exp(power), max=ALPHA_MAX)
    keep = (power <= 0) & (alpha >= ALPHA_MIN) & (dx.abs() <= rad) & (dy.abs() <= rad)
    alpha = torch.where(keep, alpha, torch.zeros_like(alpha))
    one_minus = 1.0 - alpha
    # Composited iff the running transmittance *including* this Gaussian stays >= T_MIN (monotone in k, so this
    # also encodes "all earlier ones were composited"); skipped pairs have alpha 0 and leave T unchanged.
    with torch.no_grad():
        composited = torch.cumprod(one_minus, dim=-1) >= T_MIN
    alpha = torch.where(composited, alpha, torch.zeros_like(alpha))
    t_incl = torch.cumprod(1.0 - alpha, dim=-1)
    t_before = torch.cat([torch.ones_like(t_incl[..., :1]), t_incl[..., :-1]], dim=-1)
    w = alpha * t_before  # [C, P, K]
    rgb = torch.einsum("cpk,ckd->cpd", w, col)
    dsum = (w * dep).sum(-1, keepdim=True)
    t_final = t_incl[..., -1:]
    rgb = rgb + t_final * background
    return torch.cat([rgb, dsum, 1.0 - t_final], dim=-1)


def rasterize_torch(
    means2d: Tensor,
    conics: Tensor,
    colors: Tensor,
    opacities: Tensor,
    depths: Tensor,
    radii: Tensor,
    width: int,
    height: int,
    background: Tensor,
    chunk_elems: int = DEFAULT_CHUNK_ELEMS,
) -> tuple[Tensor, Tensor, Tensor]:
    """Pure-torch reference rasterizer (see :func:`rasterize`); any device, float32 or float64."""
    width, height = int(width), int(height)
    device, dtype = means2d.device, means2d.dtype
    gauss_ids, tile_counts, (tiles_x, tiles_y) = bin_gaussians(means2d, depths, radii, width, height)
    n = means2d.shape[0]
    n_tiles = tiles_x * tiles_y

    # Per-Gaussian parameter rows plus one padding row (opacity 0, radius -1: never composited).
    params = torch.cat(
        [
            means2d,
            conics,
            opacities[:, None],
            colors,
            depths[:, None],
            radii.to(dtype)[:, None],
        ],
        dim=1,
    )
    pad = torch.zeros(1, 11, dtype=dtype, device=device)
    pad[0, 10] = -1.0
    params = torch.cat([params, pad], dim=0)

    # Pixel coordinates of every tile slot; slots outside the image are computed and dropped at the end.
    ly, lx = torch.meshgrid(torch.arange(TILE, device=device), torch.arange(TILE, device=device), indexing="ij")
    tile_ids = torch.arange(n_tiles, device=device)
    px = (tile_ids % tiles_x)[:, None] * TILE + lx.reshape(1, -1)  # [n_tiles, 256]
    py = (tile_ids // tiles_x)[:, None] * TILE + ly.reshape(1, -1)
    pix_all = torch.stack([px, py], dim=-1).to(dtype)

    # Tiles grouped by list length (less padding per chunk); chunk sizes bounded by chunk_elems pairs.
    tile_start = torch.cumsum(tile_counts, 0) - tile_counts
    counts_sorted, tile_order = torch.sort(tile_counts, stable=True)
    counts_list = counts_sorted.tolist()
    empty_val = torch.cat([background, torch.zeros(2, dtype=dtype, device=device)])
    pieces, piece_tiles = [], []
    need_grad = torch.is_grad_enabled() and any(
        t.requires_grad for t in (means2d, conics, colors, opacities, depths, background)
    )
    i = 0
    while i < n_tiles:
        k = counts_list[i]
        if k == 0:
            j = i
            while j < n_tiles and counts_list[j] == 0:
                j += 1
            tiles = tile_order[i:j]
            pieces.append(empty_val.expand(j - i, TILE * TILE, 5))
            piece_tiles.append(tiles)
            i = j
            continue
        # Grow the chunk while the padded pair count (tiles * 256 * K_max) stays within budget.
        j = i + 1
        while j < n_tiles and (j - i + 1) * TILE * TILE * counts_list[j] <= chunk_elems:
            j += 1
        kmax = counts_list[j - 1]
        tiles = tile_order[i:j]
        slot = torch.arange(kmax, device=device)
        idx = tile_start[tiles][:, None] + slot[None, :]
        valid = slot[None, :] < tile_counts[tiles][:, None]
        gidx = torch.where(valid, gauss_ids[idx.clamp(max=max(gauss_ids.numel() - 1, 0))], torch.full_like(idx, n))
        chunk_params = params[gidx]  # [C, K, 11]
        if need_grad:
            res = checkpoint(_composite_chunk, pix_all[tiles], chunk_params, background, use_reentrant=False)
        else:
            res = _composite_chunk(pix_all[tiles], chunk_params, background)
        pieces.append(res)
        piece_tiles.append(tiles)
        i = j
    allres = torch.cat(pieces, 0)  # [n_tiles, 256, 5] in tile_order
    inv = torch.empty_like(tile_order)
    inv[torch.cat(piece_tiles)] = torch.arange(n_tiles, device=device)
    # Image pixel (y, x) -> (tile, slot) in allres.
    ys, xs = torch.meshgrid(torch.arange(height, device=device), torch.arange(width, device=device), indexing="ij")
    tile_of = (ys // TILE) * tiles_x + xs // TILE
    slot_of = (ys % TILE) * TILE + xs % TILE
    flat = allres.reshape(-1, 5)[(inv[tile_of] * (TILE * TILE) + slot_of).reshape(-1)]  # [H*W, 5]
    img = flat.reshape(height, width, 5)
    color = img[..., :3].permute(2, 0, 1)
    return color, img[..., 3], img[..., 4]


def num_pairs(means2d: Tensor, radii: Tensor, width: int, height: int) -> int:
    """Number of (tile-pixel, Gaussian) pairs the tiled backends evaluate (for benchmark floors)."""
    tx0, tx1, ty0, ty1 = _tile_ranges(means2d, radii, width, height)
    cnt = (tx1 - tx0 + 1).clamp(min=0) * (ty1 - ty0 + 1).clamp(min=0)
    return int(cnt.sum()) * TILE * TILE


__all__ = ["rasterize", "rasterize_torch", "bin_gaussians", "num_pairs", "TILE", "ALPHA_MIN", "ALPHA_MAX", "T_MIN"]
