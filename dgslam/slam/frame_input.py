"""A frame as the loop works on it: cropped to multiples of 8, depth moved to the colour instant, tensors on the
device, semantic prior and grey levels computed once (:class:`FrameInputs.prepare`).

The loop's other parts read :class:`FrameInput` and never the raw :class:`dgslam.data.Frame` again, so the crop,
the retiming and the conversions are written here only.
"""
from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass
from typing import Optional

import numpy as np
import torch

from dgslam.data.frame import Frame
from dgslam.geometry import rolling_shutter
from dgslam.geometry.camera import Intrinsics
from dgslam.slam.retime import body_velocity, retime_depth
from dgslam.slam.trajectory import OnlineTrajectory

Tensor = torch.Tensor
log = logging.getLogger("dgslam.slam")

CROP_MULTIPLE = 8  # the front end's 1/8 grid: frames are cut to multiples of 8 pixels (right and bottom border)


def crop_to_multiple(frame: Frame, multiple: int = CROP_MULTIPLE) -> Frame:
    """Cut the right/bottom border so ``H, W`` are multiples of ``multiple`` (intrinsics keep cx, cy)."""
    H, W = frame.depth.shape
    h, w = H - H % multiple, W - W % multiple
    if (h, w) == (H, W):
        return frame
    intr = dataclasses.replace(frame.intrinsics, width=w, height=h)
    sem = None if frame.semantic is None else frame.semantic[:h, :w]
    return dataclasses.replace(frame, rgb=frame.rgb[:h, :w], depth=frame.depth[:h, :w], intrinsics=intr, semantic=sem)


def cropped_intrinsics(intr: Intrinsics, multiple: int = CROP_MULTIPLE) -> Intrinsics:
    """The camera of :func:`crop_to_multiple`'s frames."""
    return dataclasses.replace(intr, width=intr.width - intr.width % multiple,
                               height=intr.height - intr.height % multiple)


@dataclass(frozen=True)
class FrameInput:
    """One frame ready for the loop (all tensors on the run's device, at the cropped resolution ``H x W``).

    frame: the cropped (and retimed) :class:`Frame` (the front end takes it as it is);
    rgb ``[3, H, W]`` float32 in [0, 1]; depth ``[H, W]`` float32 metres (0 = none);
    semantic ``[H, W]`` bool (True = dynamic) or None; grey ``[H, W]`` float32 (the mean of the colour channels).
    """

    frame: Frame
    rgb: Tensor
    depth: Tensor
    semantic: Optional[Tensor]
    grey: Tensor

    @property
    def index(self) -> int:
        return int(self.frame.index)

    @property
    def timestamp(self) -> float:
        return float(self.frame.timestamp)

    @property
    def static_prior(self) -> Optional[Tensor]:
        """``[H, W]`` bool static mask from the semantic prior alone (None: no prior)."""
        return None if self.semantic is None else ~self.semantic

    @property
    def static_or_all(self) -> Tensor:
        """``[H, W]`` bool static mask from the prior, every pixel static without one."""
        return torch.ones_like(self.depth, dtype=torch.bool) if self.semantic is None else ~self.semantic


class FrameInputs:
    """Turns :class:`Frame` records into :class:`FrameInput` (see the module docstring); owns the record of frames
    skipped because their time stamp did not advance.

    Args:
        intr: the run's camera after the crop; use_semantic: ``masks.use_semantic``; semantic: the provider
        (``mask(name, rgb, shape)``; None = only ``Frame.semantic``); retime: ``data.retime_depth``; readout_s: the
        colour rolling shutter's readout in seconds (``data.readout_ms`` resolved; 0 = global shutter); velocity_span:
        ``data.velocity_span``.
    """

    def __init__(self, intr: Intrinsics, device: torch.device, use_semantic: bool, semantic=None, retime: bool = True,
                 readout_s: float = 0.0, velocity_span: int = 1):
        self.intr = intr
        self.device = device
        self.use_semantic = use_semantic
        self.semantic = semantic
        self.retime = retime
        self.readout_s = float(readout_s)
        self.velocity_span = int(velocity_span)
        self.velocities: dict[int, list[float]] = {}  # frame index -> the body velocity its images were moved with
        self.skipped: list[int] = []  # frames dropped because their time stamp did not advance
        self._last_seen: Optional[tuple[int, float]] = None  # (index, time stamp) of the last frame accepted
        self.retime_s = 0.0  # seconds spent moving depth images (counted as front-end time)

    def state_dict(self) -> dict:
        return {"skipped": list(self.skipped), "last_seen": self._last_seen, "retime_s": self.retime_s,
                "velocities": dict(self.velocities)}

    def load_state_dict(self, state: dict) -> None:
        self.skipped = [int(i) for i in state["skipped"]]
        self._last_seen = None if state["last_seen"] is None else (int(state["last_seen"][0]),
                                                                    float(state["last_seen"][1]))
        self.retime_s = float(state["retime_s"])
        self.velocities = {int(k): list(v) for k, v in state.get("velocities", {}).items()}

    def semantic_mask(self, frame: Frame) -> Optional[Tensor]:
        """``[H, W]`` bool semantic prior of ``frame`` (True = dynamic), or None."""
        if not self.use_semantic:
            return None
        m = frame.semantic
        if m is None and self.semantic is not None:
            m = self.semantic.mask(frame.name, frame.rgb, frame.depth.shape)
        if m is None:
            return None
        return torch.as_tensor(np.ascontiguousarray(m), device=self.device).to(torch.bool)

    def static_of(self, frame: Frame) -> Optional[Tensor]:
        """A frame's own static mask from the prior (the trajectory filler's second pass)."""
        sem = self.semantic_mask(frame)
        return None if sem is None else ~sem

    def prepare(self, frame: Frame, trajectory: OnlineTrajectory) -> Optional[FrameInput]:
        """The frame checked (type, size, index not seen, time stamp after the last one) and converted; None when
        it is skipped for its time stamp (recorded in :attr:`skipped`)."""
        if not isinstance(frame, Frame):
            raise TypeError(f"DGSLAM.step takes dgslam.data.Frame records, got {type(frame).__name__}")
        frame = crop_to_multiple(frame)
        if (frame.intrinsics.width, frame.intrinsics.height) != (self.intr.width, self.intr.height):
            raise ValueError(
                f"frame {frame.index} ({frame.name}): {frame.intrinsics.width}x{frame.intrinsics.height} does not "
                f"match the run's {self.intr.width}x{self.intr.height}"
            )
        if trajectory.has(frame.index):
            raise ValueError(f"frame index {frame.index} ({frame.name}) was already tracked")
        if self._last_seen is not None and not float(frame.timestamp) > self._last_seen[1]:
            log.warning("frame %d (%s): time stamp %.6f is not after frame %d's %.6f: frame skipped", frame.index,
                        frame.name, frame.timestamp, self._last_seen[0], self._last_seen[1])
            self.skipped.append(int(frame.index))
            return None
        self._last_seen = (int(frame.index), float(frame.timestamp))
        frame = self._retime(frame, trajectory)
        rgb = torch.from_numpy(np.ascontiguousarray(frame.rgb)).to(self.device, torch.float32).permute(2, 0, 1).contiguous()
        depth = torch.from_numpy(np.ascontiguousarray(frame.depth)).to(self.device, torch.float32)
        sem = self.semantic_mask(frame)
        return FrameInput(frame, rgb, depth, sem, rgb.mean(0))

    def _retime(self, frame: Frame, trajectory: OnlineTrajectory) -> Frame:
        """``data.retime_depth``: the frame's depth moved to its colour instant (dgslam.slam.retime); with a rolling
        shutter (``data.readout_ms``) its colour rows rectified to that instant (dgslam.geometry.rolling_shutter);
        both at the camera's velocity from the last two tracked poses, which is kept for :meth:`replay`."""
        vel_from = trajectory.last_two(self.velocity_span)
        if vel_from is None:
            return frame
        (t1, P1), (t2, P2) = vel_from
        if t2 <= t1:
            return frame
        vel = body_velocity(P1, P2, t2 - t1)
        out = self._move(frame, vel)
        if out is not frame:
            self.velocities[int(frame.index)] = vel.tolist()
        return out

    def replay(self, frame: Frame) -> Frame:
        """A frame seen before, cropped and moved exactly as :meth:`prepare` moved it then (the trajectory filler's
        second pass sees the images the tracker saw)."""
        frame = crop_to_multiple(frame)
        vel = self.velocities.get(int(frame.index))
        return frame if vel is None else self._move(frame, torch.tensor(vel, dtype=torch.float64))

    def _move(self, frame: Frame, vel: Tensor) -> Frame:
        """The depth retimed and the colour rectified at body velocity ``vel [6]`` (per second), as configured."""
        dt = 0.0 if frame.depth_timestamp is None else float(frame.depth_timestamp) - float(frame.timestamp)
        do_depth = self.retime and abs(dt) >= 1e-6
        if not do_depth and self.readout_s == 0.0:
            return frame
        t0 = time.perf_counter()
        if do_depth:
            depth = retime_depth(torch.from_numpy(np.ascontiguousarray(frame.depth)), self.intr, vel, dt).numpy()
            frame = dataclasses.replace(frame, depth=depth)
        if self.readout_s > 0.0:
            rgb = torch.from_numpy(np.ascontiguousarray(frame.rgb)).permute(2, 0, 1)
            rgb = rolling_shutter.rectify(rgb, self.intr, vel[3:], self.readout_s).permute(1, 2, 0).numpy()
            frame = dataclasses.replace(frame, rgb=np.ascontiguousarray(rgb))
        self.retime_s += time.perf_counter() - t0
        return frame
