"""Per-frame histories pickled as a few arrays instead of thousands of small objects.

A run's state keeps one small tensor (a pose) or one small record per frame it has seen. Pickling that object by
object costs ~20 us each, so a checkpoint after every keyframe grew with the run's length (1.1 s per checkpoint
at 800 frames of a 320x240 run, BENCHMARKS.md "Long runs"). :func:`pack_tensor_dict` and friends turn such a
history into one stacked tensor plus an index array (one blob of the checkpoint store) and back; the unpacked
tensors are fresh copies, equal in value, dtype and device to the originals.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np
import torch

Tensor = torch.Tensor


@dataclass
class PackedTensors:
    """``n`` same-shaped tensors stacked into ``values [n, ...]`` (None when ``n == 0``)."""

    n: int
    values: Optional[Tensor]


def pack_tensors(ts: list[Tensor]) -> PackedTensors | list[Tensor]:
    """A list of tensors -> :class:`PackedTensors`; the list itself when they differ in shape, dtype or device or
    need gradients (nothing is lost: :func:`unpack_tensors` passes a list through)."""
    if not ts:
        return PackedTensors(0, None)
    t0 = ts[0]
    if any(t.requires_grad or t.shape != t0.shape or t.dtype != t0.dtype or t.device != t0.device for t in ts):
        return list(ts)
    return PackedTensors(len(ts), torch.stack([t.detach() for t in ts]))


def unpack_tensors(p: PackedTensors | list[Tensor]) -> list[Tensor]:
    """Inverse of :func:`pack_tensors` (each row a separate tensor); a list (not packable, or a checkpoint written
    before the packing) is passed through."""
    if isinstance(p, list):
        return p
    if p.n == 0:
        return []
    return [row.clone() for row in p.values.unbind(0)]


@dataclass
class PackedDict:
    """A ``dict[int, Tensor]`` as ``keys [n]`` int64 and packed values (insertion order kept)."""

    keys: np.ndarray
    values: PackedTensors | list[Tensor]


def pack_tensor_dict(d: dict[int, Tensor]) -> PackedDict:
    return PackedDict(np.asarray(list(d.keys()), dtype=np.int64), pack_tensors(list(d.values())))


def unpack_tensor_dict(p: PackedDict | dict) -> dict[int, Tensor]:
    """Inverse of :func:`pack_tensor_dict`; a plain dict (a checkpoint written before the packing) is passed through."""
    if isinstance(p, dict):
        return p
    return dict(zip(p.keys.tolist(), unpack_tensors(p.values)))


def pack_int_dict(d: dict[int, int]) -> np.ndarray:
    """``dict[int, int]`` -> ``[n, 2]`` int64 (insertion order kept)."""
    return np.asarray(list(d.items()), dtype=np.int64).reshape(-1, 2)


def unpack_int_dict(a: np.ndarray | dict) -> dict[int, int]:
    """Inverse of :func:`pack_int_dict`; a plain dict (a checkpoint written before the packing) is passed through."""
    if isinstance(a, dict):
        return a
    return {int(k): int(v) for k, v in a.tolist()}
