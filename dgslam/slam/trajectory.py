"""The online trajectory: each frame's pose as known right after it was tracked (the only writer is the loop)."""
from __future__ import annotations

from typing import Optional

import numpy as np
import torch

from dgslam.utils import packed

Tensor = torch.Tensor


class OnlineTrajectory:
    """Time stamps (s), camera-to-world poses ``[4, 4]`` float64 on the host, and each frame's position in step order.

    A frame that got no pose (tracking lost, unusable, skipped) has no row.
    """

    def __init__(self):
        self.timestamps: list[float] = []
        self.poses: list[Tensor] = []
        self.position: dict[int, int] = {}  # Frame.index -> row

    @property
    def num_frames(self) -> int:
        return len(self.timestamps)

    def has(self, index: int) -> bool:
        return index in self.position

    def commit(self, index: int, timestamp: float, pose_c2w: Tensor) -> None:
        """Frame ``index`` gets the next row with this pose (kept on the host: a no-op on the CPU)."""
        self.position[index] = len(self.timestamps)
        self.timestamps.append(float(timestamp))
        self.poses.append(pose_c2w.cpu())

    def last_two(self, span: int = 1) -> Optional[tuple[tuple[float, Tensor], tuple[float, Tensor]]]:
        """``((t, pose), (t, pose))`` of the row ``span`` rows before the last (or the first row, when there are
        fewer) and of the last, oldest first (None with fewer than two rows)."""
        if len(self.poses) < 2:
            return None
        k = -1 - min(max(int(span), 1), len(self.poses) - 1)
        return (self.timestamps[k], self.poses[k]), (self.timestamps[-1], self.poses[-1])

    def rows_of(self, indices: list[int]) -> list[int]:
        return [self.position[k] for k in indices]

    def current(self) -> tuple[np.ndarray, np.ndarray]:
        """(timestamps ``[n]``, poses ``[n, 4, 4]``) of the frames tracked so far."""
        if not self.poses:
            return np.zeros(0), np.zeros((0, 4, 4))
        return np.asarray(self.timestamps), torch.stack(self.poses).numpy()

    def state_dict(self) -> dict:
        # a few arrays (dgslam.utils.packed): the cost of a checkpoint must not grow with the run
        return {"timestamps": np.asarray(self.timestamps, dtype=np.float64),
                "poses": packed.pack_tensors(self.poses), "position": packed.pack_int_dict(self.position)}

    def load_state_dict(self, state: dict) -> None:
        self.timestamps = [float(t) for t in np.asarray(state["timestamps"], dtype=np.float64).tolist()]
        self.poses = packed.unpack_tensors(state["poses"])
        self.position = packed.unpack_int_dict(state["position"])
