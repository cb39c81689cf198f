"""Procedural solid textures: multi-octave value noise evaluated at 3-D surface coordinates.

The texture of a static surface is a function of the world point, the texture of a moving part a
function of its rest-pose point, so every surface looks the same from every view (photometric
consistency), while the noise gives high-frequency, non-repeating detail everywhere.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LATTICE = 64  # lattice cells per axis (power of two; the lattice wraps)
# cells per metre of each octave and its weight; the finest is ~2 cm per cell
OCTAVE_FREQS = (1.7, 5.5, 15.0, 40.0)
OCTAVE_WEIGHTS = (0.0, 0.36, 0.36, 0.28)  # octave 0 only drives the colour blotches

PATTERN_NOISE = 0  # noisy blend of two colours
PATTERN_POSTER = 1  # hard-edged colour blotches with high contrast
PATTERN_STRIPES = 2  # noisy stripes along the first texture axis (wood, books)


@dataclass
class Materials:
    """Per-material parameters, one row per material id.

    Attributes:
        base: ``[M, 3]`` RGB in [0, 1].
        second: ``[M, 3]`` RGB in [0, 1] of the blotches.
        contrast: ``[M]`` amplitude of the high-frequency modulation (0..1).
        freq: ``[M]`` multiplier of the octave frequencies.
        pattern: ``[M]`` one of the ``PATTERN_*`` ids.
    """

    base: np.ndarray
    second: np.ndarray
    contrast: np.ndarray
    freq: np.ndarray
    pattern: np.ndarray


class SolidTexture:
    """Value-noise solid texture with a seeded lattice, per-octave rotations and offsets."""

    def __init__(self, seed: int, scale: float = 1.0):
        rng = np.random.default_rng([seed, 7919])
        self.lattice = rng.random((LATTICE, LATTICE, LATTICE), dtype=np.float32).ravel()
        self.scale = scale
        self._pad = None  # lazily built lattice rows for the fast path
        self.rot = []
        self.off = []
        for _ in OCTAVE_FREQS:
            q = rng.normal(size=4)
            q /= np.linalg.norm(q)
            x, y, z, w = q
            R = np.array(
                [
                    [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                    [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                    [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
                ]
            )
            self.rot.append(R.astype(np.float32))
            self.off.append(rng.random(3).astype(np.float32) * LATTICE)

    def value_noise(self, p: np.ndarray) -> np.ndarray:
        """Trilinear value noise with smoothstep weights at lattice coordinates ``p [N, 3]`` -> ``[N]`` in [0, 1]."""
        fl = np.floor(p)
        f = p - fl
        f = f * f * (3 - 2 * f)
        i = fl.astype(np.int64) & (LATTICE - 1)
        j = (i + 1) & (LATTICE - 1)
        L = self.lattice
        x0, y0, z0 = i[:, 0], i[:, 1] * LATTICE, i[:, 2] * LATTICE * LATTICE
        x1, y1, z1 = j[:, 0], j[:, 1] * LATTICE, j[:, 2] * LATTICE * LATTICE
        fx, fy, fz = f[:, 0], f[:, 1], f[:, 2]
        c00 = L[x0 + y0 + z0] * (1 - fx) + L[x1 + y0 + z0] * fx
        c10 = L[x0 + y1 + z0] * (1 - fx) + L[x1 + y1 + z0] * fx
        c01 = L[x0 + y0 + z1] * (1 - fx) + L[x1 + y0 + z1] * fx
        c11 = L[x0 + y1 + z1] * (1 - fx) + L[x1 + y1 + z1] * fx
        c0 = c00 * (1 - fy) + c10 * fy
        c1 = c01 * (1 - fy) + c11 * fy
        return c0 * (1 - fz) + c1 * fz

    def lattice_coords(self, k: int, p: np.ndarray, freq: np.ndarray) -> np.ndarray:
        """Lattice coordinates ``[N, 3]`` of octave ``k`` at points ``p [N, 3]`` (metres), frequency multiplier ``freq [N]``."""
        R, o = self.rot[k], self.off[k]
        q = p * (freq * np.float32(OCTAVE_FREQS[k] * self.scale))[:, None]
        # explicit 3 x 3 product: numpy's (N, 3) @ (3, 3) is slow
        return np.stack([q[:, 0] * R[i, 0] + q[:, 1] * R[i, 1] + q[:, 2] * R[i, 2] + o[i] for i in range(3)], 1)

    def octaves(self, p: np.ndarray, freq: np.ndarray, reference: bool = False) -> np.ndarray:
        """All octaves at points ``p [N, 3]`` -> ``[K, N]`` in [0, 1].

        Fast path: the lattice is stored as rows ``(v[i], v[i+x], v[i+y], v[i+x+y])`` of a lattice
        padded by one wrapped plane per axis, so the eight corners are two row gathers (planes z
        and z + 1). ``reference=True``: the plain per-corner :meth:`value_noise`.
        """
        out = np.empty((len(OCTAVE_FREQS), len(p)), np.float32)
        P = LATTICE + 1
        rows = self._rows()
        for k in range(len(OCTAVE_FREQS)):
            q = self.lattice_coords(k, p, freq)
            if reference:
                out[k] = self.value_noise(q)
                continue
            fl = np.floor(q)
            f = q - fl
            f = f * f * (3 - 2 * f)
            i = fl.astype(np.int32) & (LATTICE - 1)  # wrap (two's complement: negatives too)
            base = i[:, 0] + i[:, 1] * P + i[:, 2] * (P * P)
            z0 = np.take(rows, base, axis=0)  # [N, 4]: (x0y0, x1y0, x0y1, x1y1) at z
            z1 = np.take(rows, base + P * P, axis=0)
            fx, fy, fz = f[:, 0:1], f[:, 1], f[:, 2]
            a = z0[:, 0::2] + (z0[:, 1::2] - z0[:, 0::2]) * fx  # [N, 2]: y0, y1 at z
            b = z1[:, 0::2] + (z1[:, 1::2] - z1[:, 0::2]) * fx
            ya = a[:, 0] + (a[:, 1] - a[:, 0]) * fy
            yb = b[:, 0] + (b[:, 1] - b[:, 0]) * fy
            out[k] = ya + (yb - ya) * fz
        return out

    def _rows(self) -> np.ndarray:
        """``[(L+1)^3, 4]`` float32 rows ``(v[i], v[i+1], v[i+P], v[i+P+1])`` of the padded lattice (``P = L+1``)."""
        if self._pad is None:
            P = LATTICE + 1
            L = self.lattice.reshape(LATTICE, LATTICE, LATTICE)  # [z, y, x]
            flat = np.pad(L, ((0, 1), (0, 1), (0, 1)), mode="wrap").ravel()
            flat = np.concatenate([flat, np.zeros(P + 1, np.float32)])  # rows near the end read past it (never used)
            n = P**3
            self._pad = np.stack([flat[:n], flat[1 : n + 1], flat[P : n + P], flat[P + 1 : n + P + 1]], 1).copy()
        return self._pad

    def albedo(self, p: np.ndarray, material: np.ndarray, mats: Materials, reference: bool = False) -> np.ndarray:
        """RGB albedo ``[N, 3]`` in [0, 1] at texture coordinates ``p [N, 3]`` of materials ``material [N]``.

        ``reference=True`` evaluates the noise with the slow numpy :meth:`value_noise` (for tests).
        """
        freq = mats.freq[material].astype(np.float32)
        oct_ = self.octaves(p.astype(np.float32), freq, reference)
        low = oct_[0]
        hf = np.zeros(len(p), np.float32)
        for k in range(1, len(OCTAVE_FREQS)):
            hf += OCTAVE_WEIGHTS[k] * oct_[k]
        hf = (hf - 0.5) / 0.2  # about zero mean, unit spread
        pattern = mats.pattern[material]
        mix = np.clip((low - 0.35) / 0.3, 0, 1)
        poster = pattern == PATTERN_POSTER
        if poster.any():
            mix[poster] = (low[poster] + 0.3 * hf[poster] > 0.5).astype(np.float32)
        stripes = pattern == PATTERN_STRIPES
        if stripes.any():
            ph = p[stripes, 0] * 40.0 * freq[stripes] + 3.0 * low[stripes]
            mix[stripes] = 0.5 + 0.5 * np.sin(ph).astype(np.float32)
        base, second = mats.base[material], mats.second[material]
        col = base + (second - base) * mix[:, None]
        col = col * (1 + mats.contrast[material][:, None] * hf[:, None])
        return np.clip(col, 0, 1).astype(np.float32)
