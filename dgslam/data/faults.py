"""Sensor and stream faults injected into a loaded sequence (``data.faults``), for the reliability tests and the
recovery benchmark (scripts/bench_recovery.py).

A fault spec is a string ``KIND:FIRST-LAST`` (sequence indices, both included; ``KIND:I`` = one frame):

- ``drop``: the frames never arrive (a gap in the stream: a cable pulled, frames lost in transfer);
- ``blackout``: colour and depth all zero (the camera delivers empty frames);
- ``black``: colour all zero, depth kept (the colour sensor fails or the lights go out);
- ``zero_depth``: depth all zero (the depth sensor fails);
- ``cover``: a hand over the lens: a dark, blurred, skin-toned image, and depth invalid (closer than the sensor's
  range) except a thin rim at the border where the fingers leave a gap;
- ``repeat:I:N``: frames I+1 .. I+N carry frame I's images (a frozen driver), with their own time stamps;
- ``time_back:I``: frame I's time stamp is 0.5 s before its predecessor's (a clock jump).

Faults never touch ground truth (it stays keyed by the frames' original time stamps), so a run can be scored
against the true trajectory.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Iterator, Optional

import numpy as np

from dgslam.data.errors import DatasetError
from dgslam.data.frame import Frame

KINDS = ("drop", "blackout", "black", "zero_depth", "cover", "repeat", "time_back")
TIME_BACK_S = 0.5  # a time_back frame's stamp: this far before its predecessor's


@dataclass(frozen=True)
class Fault:
    kind: str
    first: int
    last: int
    count: int = 0  # repeat: how many copies follow frame ``first``

    def covers(self, i: int) -> bool:
        if self.kind == "repeat":
            return self.first < i <= self.first + self.count
        return self.first <= i <= self.last


def parse_fault(spec: str) -> Fault:
    """``"drop:12-39"`` -> Fault; :class:`DatasetError` naming the spec when it is malformed."""
    where = f"data.faults entry {spec!r}"
    parts = str(spec).strip().split(":")
    kind = parts[0].strip()
    if kind not in KINDS:
        raise DatasetError(f"{where}: unknown fault {kind!r} (expected one of {', '.join(KINDS)})")
    try:
        if kind == "repeat":
            if len(parts) != 3:
                raise ValueError("expected repeat:I:N")
            i, n = int(parts[1]), int(parts[2])
            if n < 1:
                raise ValueError("N must be at least 1")
            return Fault(kind, i, i + n, n)
        if len(parts) != 2:
            raise ValueError(f"expected {kind}:FIRST-LAST or {kind}:I")
        a, _, b = parts[1].partition("-")
        first, last = int(a), int(b) if b else int(a)
        if first < 0 or last < first:
            raise ValueError("FIRST must be >= 0 and LAST >= FIRST")
        return Fault(kind, first, last)
    except ValueError as e:
        raise DatasetError(f"{where}: {e}") from None


def covered_image(shape: tuple[int, int], index: int) -> tuple[np.ndarray, np.ndarray]:
    """(rgb ``[H, W, 3]``, depth ``[H, W]``) of a lens covered by a hand: dim skin tone under a smooth light gradient
    with sensor noise (seeded by ``index``), depth 0 except a 3 % rim at the right border (a gap between fingers)."""
    H, W = shape
    rng = np.random.default_rng(1000 + index)
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    light = 0.10 + 0.10 * np.exp(-(((xx - 0.7 * W) / (0.6 * W)) ** 2 + ((yy - 0.3 * H) / (0.7 * H)) ** 2))
    skin = np.array([0.85, 0.55, 0.45], np.float32)
    rgb = light[..., None] * skin + rng.normal(0, 0.01, (H, W, 3)).astype(np.float32)
    depth = np.zeros((H, W), np.float32)
    rim = max(1, int(0.03 * W))
    depth[:, W - rim:] = 2.0 + 0.01 * rng.standard_normal((H, rim)).astype(np.float32)
    return np.clip(rgb, 0, 1).astype(np.float32), depth


class FaultySequence:
    """A sequence with :class:`Fault` s applied to its frames (everything else is delegated to ``base``)."""

    def __init__(self, base, faults: list[Fault]):
        self.base = base
        self.faults = list(faults)

    def __getattr__(self, name):
        return getattr(self.base, name)

    def __len__(self) -> int:
        return len(self.base)

    def dropped(self, i: int) -> bool:
        return any(f.kind == "drop" and f.covers(i) for f in self.faults)

    def _apply(self, frame: Frame, prev_ts: Optional[float]) -> Frame:
        i = int(frame.index)
        for f in self.faults:
            if not f.covers(i):
                continue
            if f.kind == "repeat":
                src = self.base[f.first]
                frame = dataclasses.replace(frame, rgb=src.rgb, depth=src.depth, semantic=src.semantic)
            elif f.kind == "blackout":
                frame = dataclasses.replace(frame, rgb=np.zeros_like(frame.rgb), depth=np.zeros_like(frame.depth))
            elif f.kind == "black":
                frame = dataclasses.replace(frame, rgb=np.zeros_like(frame.rgb))
            elif f.kind == "zero_depth":
                frame = dataclasses.replace(frame, depth=np.zeros_like(frame.depth))
            elif f.kind == "cover":
                rgb, depth = covered_image(frame.depth.shape, i)
                frame = dataclasses.replace(frame, rgb=rgb, depth=depth)
            elif f.kind == "time_back":
                before = frame.timestamp if prev_ts is None else prev_ts
                ts = before - TIME_BACK_S
                dts = None if frame.depth_timestamp is None else ts + (frame.depth_timestamp - frame.timestamp)
                frame = dataclasses.replace(frame, timestamp=ts, depth_timestamp=dts)
        return frame

    def __getitem__(self, i: int) -> Frame:
        prev = self.base[i - 1].timestamp if (i > 0 and any(f.kind == "time_back" for f in self.faults)) else None
        return self._apply(self.base[i], prev)

    def frames_from(self, start: int) -> Iterator[Frame]:
        frames = self.base.frames_from(start) if hasattr(self.base, "frames_from") else iter(self.base)
        prev = None
        for frame in frames:
            if int(frame.index) < start:
                continue
            ts = frame.timestamp
            if not self.dropped(int(frame.index)):
                yield self._apply(frame, prev)
            prev = ts

    def __iter__(self) -> Iterator[Frame]:
        return self.frames_from(0)

    def __repr__(self) -> str:
        return f"FaultySequence({self.base!r}, {len(self.faults)} faults)"


def with_faults(seq, specs: list[str]):
    """``seq`` with the faults ``specs`` name (``data.faults``); ``seq`` itself when there are none."""
    if not specs:
        return seq
    faults = [parse_fault(s) for s in specs]
    for f in faults:
        if f.first >= len(seq):
            raise DatasetError(f"data.faults entry {f.kind}:{f.first}: the sequence has only {len(seq)} frames")
    return FaultySequence(seq, faults)
