"""All-pairs correlation pyramid and its windowed bilinear lookup (DROID/RAFT style).

For an edge (i -> j), the correlation volume is ``C[p, q] = <f_i(p) / 4, f_j(q) / 4>`` over all
cells p of frame i and q of frame j (1/8 grid). Level l averages C over 2^l x 2^l blocks of q.
The lookup at coords x (1/8-grid pixel coords in frame j) samples, at each level, the
(2r+1)^2 window ``x / 2^l + (dx, dy)``, dx, dy in [-r, r], bilinearly with zeros outside, and
stacks the channels level-major, then dx, then dy (the order of DROID's ``corr_index`` kernel,
which its trained weights expect): 4 levels x 49 = 196 channels for radius 3.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

Tensor = torch.Tensor

FEATURE_SCALE = 4.0  # each feature map is divided by this before the dot product (DROID)


def correlation_volume(fmap1: Tensor, fmap2: Tensor) -> Tensor:
    """fmap1, fmap2 [E, C, h, w] -> all-pairs correlation [E, h, w, h, w]."""
    E, C, h, w = fmap1.shape
    a = fmap1.reshape(E, C, h * w) / FEATURE_SCALE
    b = fmap2.reshape(E, C, h * w) / FEATURE_SCALE
    return torch.bmm(a.transpose(1, 2), b).reshape(E, h, w, h, w)


def window_offsets(radius: int, dtype=torch.float32, device=None) -> Tensor:
    """[(2r+1), (2r+1), 2] offsets (dx, dy) with dx along the first axis (DROID's order)."""
    d = torch.arange(-radius, radius + 1, dtype=dtype, device=device)
    dx, dy = torch.meshgrid(d, d, indexing="ij")
    return torch.stack([dx, dy], -1)


class CorrPyramid:
    """Correlation pyramid of E edges; call with coords [E, h, w, 2] -> [E, levels*(2r+1)^2, h, w].

    Example::

        pyr = CorrPyramid(fmaps[ii], fmaps[jj], num_levels=4, radius=3)
        corr = pyr(coords)  # [E, 196, h, w]
    """

    def __init__(self, fmap1: Tensor, fmap2: Tensor, num_levels: int = 4, radius: int = 3):
        self.num_levels = num_levels
        self.radius = radius
        corr = correlation_volume(fmap1, fmap2)
        E, h, w, h2, w2 = corr.shape
        self.shape = (E, h, w)
        corr = corr.reshape(E * h * w, 1, h2, w2)
        self.levels: list[Tensor] = []
        for _ in range(num_levels):
            self.levels.append(corr)
            corr = F.avg_pool2d(corr, 2, stride=2) if min(corr.shape[-2:]) >= 2 else corr[..., :0, :0]

    def __call__(self, coords: Tensor) -> Tensor:
        E, h, w = self.shape
        if coords.shape != (E, h, w, 2):
            raise ValueError(f"coords must be {(E, h, w, 2)}, got {tuple(coords.shape)}")
        rd = 2 * self.radius + 1
        off = window_offsets(self.radius, coords.dtype, coords.device)  # [rd, rd, 2]
        out = []
        for lvl, vol in enumerate(self.levels):
            H2, W2 = vol.shape[-2:]
            if H2 == 0 or W2 == 0:
                out.append(coords.new_zeros(E, rd * rd, h, w))
                continue
            xy = coords.reshape(E * h * w, 1, 1, 2) / 2**lvl + off[None]  # [N, rd, rd, 2]
            grid = torch.stack([(2 * xy[..., 0] + 1) / W2 - 1, (2 * xy[..., 1] + 1) / H2 - 1], -1)
            s = F.grid_sample(vol.to(coords.dtype), grid, mode="bilinear", padding_mode="zeros", align_corners=False)
            out.append(s.reshape(E, h, w, rd * rd).permute(0, 3, 1, 2))
        return torch.cat(out, 1)

    def select(self, index: Tensor) -> "CorrPyramid":
        """The pyramid of edges ``index`` ([K] long or [E] bool)."""
        E, h, w = self.shape
        new = object.__new__(CorrPyramid)
        new.num_levels, new.radius = self.num_levels, self.radius
        keep = torch.arange(E, device=self.levels[0].device)[index]
        new.shape = (int(keep.numel()), h, w)
        new.levels = [v.reshape(E, h * w, *v.shape[-2:])[keep].reshape(-1, 1, *v.shape[-2:]) for v in self.levels]
        return new

    def state_dict(self) -> dict:
        """The pyramid as plain data: ``levels`` (the volumes, finest first), ``shape`` [E, h, w], ``num_levels``,
        ``radius``; :meth:`from_state_dict` rebuilds it without computing the volumes again."""
        return {"levels": list(self.levels), "shape": list(self.shape), "num_levels": self.num_levels,
                "radius": self.radius}

    @classmethod
    def from_state_dict(cls, state: dict) -> "CorrPyramid":
        new = object.__new__(cls)
        new.num_levels, new.radius = int(state["num_levels"]), int(state["radius"])
        new.shape = tuple(int(x) for x in state["shape"])
        new.levels = list(state["levels"])
        return new


def corr_lookup_reference(volume: Tensor, coords: Tensor, radius: int) -> Tensor:
    """Slow twin of one pyramid level: the scatter form of DROID's ``corr_index`` kernel.

    volume [h, w, H2, W2]; coords [h, w, 2] (already divided by 2^level) -> [(2r+1)^2, h, w].
    """
    h, w, H2, W2 = volume.shape
    rd = 2 * radius + 1
    out = torch.zeros(rd, rd, h, w, dtype=volume.dtype)
    for y in range(h):
        for x in range(w):
            x0, y0 = float(coords[y, x, 0]), float(coords[y, x, 1])
            fx, fy = int(torch.floor(torch.tensor(x0))), int(torch.floor(torch.tensor(y0)))
            dx, dy = x0 - fx, y0 - fy
            for i in range(rd + 1):
                for j in range(rd + 1):
                    x1, y1 = fx - radius + i, fy - radius + j
                    if not (0 <= x1 < W2 and 0 <= y1 < H2):
                        continue
                    s = volume[y, x, y1, x1]
                    if i > 0 and j > 0:
                        out[i - 1, j - 1, y, x] += s * dx * dy
                    if i > 0 and j < rd:
                        out[i - 1, j, y, x] += s * dx * (1 - dy)
                    if i < rd and j > 0:
                        out[i, j - 1, y, x] += s * (1 - dx) * dy
                    if i < rd and j < rd:
                        out[i, j, y, x] += s * (1 - dx) * (1 - dy)
    return out.reshape(rd * rd, h, w)
