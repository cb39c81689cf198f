"""A growing table of texture materials (colours and pattern per object)."""
from __future__ import annotations

import numpy as np

from dgslam.data.synthetic.texture import PATTERN_NOISE, Materials


class MaterialTable:
    """Collects material rows; :meth:`arrays` freezes them into :class:`Materials`."""

    def __init__(self, rng: np.random.Generator, rows: list | None = None):
        self.rng = rng
        self.rows: list[tuple] = [] if rows is None else rows

    def fork(self, rng: np.random.Generator) -> "MaterialTable":
        """A view that adds to the same rows but draws its jitter from ``rng`` (separate random streams)."""
        return MaterialTable(rng, self.rows)

    def add(self, base, second=None, contrast: float = 0.35, freq: float = 1.0, pattern: int = PATTERN_NOISE, jitter: float = 0.06) -> int:
        """Add a material (RGB in [0, 1], colours jittered by ``jitter``) and return its id."""
        base = np.clip(np.asarray(base, float) + self.rng.uniform(-jitter, jitter, 3), 0.02, 0.98)
        if second is None:
            second = base * self.rng.uniform(0.55, 0.8) + self.rng.uniform(0.0, 0.15, 3)
        second = np.clip(np.asarray(second, float) + self.rng.uniform(-jitter, jitter, 3), 0.02, 0.98)
        self.rows.append((base, second, contrast, freq * self.rng.uniform(0.85, 1.15), pattern))
        return len(self.rows) - 1

    def random_color(self, lo: float = 0.15, hi: float = 0.9) -> np.ndarray:
        return self.rng.uniform(lo, hi, 3)

    def arrays(self) -> Materials:
        b, s, c, f, p = zip(*self.rows)
        return Materials(
            base=np.array(b, np.float32),
            second=np.array(s, np.float32),
            contrast=np.array(c, np.float32),
            freq=np.array(f, np.float32),
            pattern=np.array(p, np.int64),
        )
