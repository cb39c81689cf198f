"""The semantic-prior interface: one dynamic mask per colour frame, looked up by the frame's name."""
from __future__ import annotations

from typing import Optional

import numpy as np


class SemanticProvider:
    """Gives ``M_sg`` (paper eq. (7)) for a colour frame.

    ``mask(name, rgb, shape)`` returns ``[H, W]`` bool (True = dynamic) or ``None`` when the
    provider gives no prior. ``name`` is the colour file's stem (``Frame.name``); ``rgb`` is the
    ``[H, W, 3]`` image (float in [0, 1] or uint8), needed only by providers that run a model;
    ``shape`` is the expected ``(H, W)``.
    """

    name = "base"

    def mask(self, name: str, rgb: Optional[np.ndarray] = None, shape: Optional[tuple[int, int]] = None) -> Optional[np.ndarray]:
        raise NotImplementedError


class NoSemantic(SemanticProvider):
    """``provider: none``: no semantic prior (the depth warp alone decides)."""

    name = "none"

    def mask(self, name, rgb=None, shape=None):
        return None
