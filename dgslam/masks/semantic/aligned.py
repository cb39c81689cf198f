"""A semantic provider whose masks match the loader's frames (resize/crop applied to file-based masks)."""
from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from dgslam.masks.semantic.files import FileMaskProvider


class FrameAlignedSemantic:
    """A semantic provider whose masks are put through the loader's resize/crop so they match the frames.

    File-based providers give masks at the files' (native) size; this applies the sequence's
    :class:`dgslam.data.images.FrameGeometry` to them (nearest neighbour), or a nearest resize when no geometry is
    known.
    """

    def __init__(self, provider, geometry=None):
        self.provider = provider
        self.geometry = None if geometry is None else dataclasses.replace(geometry, depth_trunc=0.0)
        self.name = getattr(provider, "name", "semantic")

    def mask(self, name, rgb=None, shape=None):
        if isinstance(self.provider, FileMaskProvider):  # files hold native-size masks: read as they are
            m = self.provider.mask(name, None, None)
        else:  # a model runs on the frame itself
            m = self.provider.mask(name, rgb, shape)
        if m is None or shape is None or tuple(m.shape) == tuple(shape):
            return m
        m = np.asarray(m).astype(np.float32)
        native = None if self.geometry is None else self.geometry.camera.intrinsics
        if native is not None and m.shape == (native.height, native.width):
            _, m = self.geometry.apply(np.zeros(m.shape + (3,), np.float32), m)
        if tuple(m.shape) != tuple(shape):
            m = cv2.resize(m, (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST)
        return m > 0.5
