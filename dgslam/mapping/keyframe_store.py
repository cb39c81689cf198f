"""The mapper's keyframe store: a mapping ``frame index -> MapKeyframe`` whose images need not all be in memory.

``in_memory`` keyframes (the most recently used) keep their colour and depth in RAM (``mapping.keyframes_in_memory``);
the colour and depth of the others are written once to ``folder/<frame>.pt`` (they never change after the keyframe is
made) and read back when the keyframe is used again (the mapping window of a revisited place, the outputs at the
end). Poses, static masks and exposures stay in memory and can change freely. So the memory a long run needs is set
by the config, not by the sequence's length; the results are the same either way (the files hold the exact tensors).
"""
from __future__ import annotations

import os
from collections import OrderedDict
from pathlib import Path
from typing import Iterator, MutableMapping, Optional

import torch

from dgslam.mapping.keyframe import MapKeyframe
from dgslam.utils.io import atomic_path


class KeyframeStore(MutableMapping):
    """See the module docstring. ``in_memory <= 0``: every keyframe's images stay in memory (``folder`` unused)."""

    def __init__(self, in_memory: int = 0, folder: Optional[str | os.PathLike] = None):
        self.in_memory = int(in_memory)
        self.folder = None if folder is None else Path(folder)
        self._kf: dict[int, MapKeyframe] = {}
        self._loaded: OrderedDict[int, None] = OrderedDict()  # keyframes whose images are in memory, oldest first
        self._written: set[int] = set()
        self.loads = 0  # images read back from disk (for the benchmarks)

    # ------------------------------------------------------------------ mapping protocol
    def __getitem__(self, k: int) -> MapKeyframe:
        kf = self._kf[k]
        if kf.rgb is None:
            data = torch.load(self._path(k), map_location=kf.static.device, weights_only=True)
            kf.rgb, kf.depth = data["rgb"], data["depth"]
            self.loads += 1
        self._touch(k)
        return kf

    def __setitem__(self, k: int, kf: MapKeyframe) -> None:
        self._kf[k] = kf
        self._written.discard(k)
        self._touch(k)

    def __delitem__(self, k: int) -> None:
        del self._kf[k]
        self._loaded.pop(k, None)

    def __iter__(self) -> Iterator[int]:
        return iter(self._kf)

    def __len__(self) -> int:
        return len(self._kf)

    def __contains__(self, k) -> bool:
        return k in self._kf

    def meta(self, k: int) -> MapKeyframe:
        """Keyframe ``k`` without reading its images back (``rgb``/``depth`` may be None): pose, static, exposure."""
        return self._kf[k]

    @property
    def resident(self) -> int:
        """Keyframes whose images are in memory now."""
        return len(self._loaded)

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        """Every keyframe's fields (images None where spilled: their files stay in ``folder``) and the store's
        bookkeeping."""
        return {"keyframes": [(kf.frame_index, kf.rgb, kf.depth, kf.static, kf.pose_c2w, kf.exposure)
                              for kf in self._kf.values()],
                "loaded": list(self._loaded), "written": sorted(self._written), "loads": self.loads}

    def load_state_dict(self, state: dict) -> None:
        self._kf = {int(k): MapKeyframe(int(k), rgb, depth, static, pose, tuple(expo))
                    for k, rgb, depth, static, pose, expo in state["keyframes"]}
        self._loaded = OrderedDict((int(k), None) for k in state["loaded"])
        self._written = set(int(k) for k in state["written"])
        self.loads = int(state["loads"])

    # ------------------------------------------------------------------ spilling
    def _path(self, k: int) -> Path:
        if self.folder is None:
            raise RuntimeError("KeyframeStore: no folder to keep keyframe images in (mapping.keyframes_in_memory > 0)")
        return self.folder / f"{k:06d}.pt"

    def _touch(self, k: int) -> None:
        self._loaded[k] = None
        self._loaded.move_to_end(k)
        if self.in_memory <= 0:
            return
        while len(self._loaded) > self.in_memory:
            old, _ = self._loaded.popitem(last=False)
            kf = self._kf[old]
            if old not in self._written:
                with atomic_path(self._path(old)) as tmp:
                    torch.save({"rgb": kf.rgb, "depth": kf.depth}, tmp)
                self._written.add(old)
            kf.rgb = kf.depth = None
