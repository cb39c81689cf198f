"""The built-in person segmenter's masks, computed once per frame and kept on disk (``semantic_auto/``).

A model prior (``provider: mediapipe``, or ``auto`` when it picks the segmenter) costs a network evaluation per frame.
:class:`CachedPrior` writes each frame's mask as a 0/255 PNG named after the colour frame, in
``<sequence>/semantic_auto/<provider>-<key>/`` when the sequence folder is writable, else in the run folder's
``semantic_auto/<provider>-<key>/``; a later run of the same sequence reads them instead of running the model.
``<key>`` is a hash of what decides the mask (the provider, the model file's bytes, its threshold), so a changed
model or threshold never reads stale masks. Masks are binary, so a cached mask equals the computed one exactly:
a second run gives the same result as the first. Files are written atomically (a killed run leaves none torn).
"""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Optional

import cv2
import numpy as np

from dgslam.masks.semantic.base import SemanticProvider
from dgslam.utils.io import write_bytes_atomic, write_text_atomic

FOLDER = "semantic_auto"


def prior_key(provider: SemanticProvider) -> str:
    """Eight hex digits naming what decides ``provider``'s masks (its name, model bytes, threshold)."""
    h = hashlib.sha256(provider.name.encode())
    model = getattr(provider, "model_path", None)
    if model is not None and Path(model).is_file():
        h.update(Path(model).read_bytes())
    h.update(repr(getattr(provider, "threshold", None)).encode())
    return h.hexdigest()[:8]


def cache_folder(provider: SemanticProvider, sequence_dir: Optional[str | os.PathLike],
                 run_dir: str | os.PathLike) -> Path:
    """Where ``provider``'s masks are kept: beside the sequence when that folder is writable, else in the run."""
    sub = f"{provider.name}-{prior_key(provider)}"
    if sequence_dir is not None and os.access(sequence_dir, os.W_OK):
        return Path(sequence_dir) / FOLDER / sub
    return Path(run_dir) / FOLDER / sub


class CachedPrior(SemanticProvider):
    """``inner``'s masks, read from ``folder`` when there, else computed and written there (module docstring)."""

    def __init__(self, inner: SemanticProvider, folder: str | os.PathLike):
        self.inner = inner
        self.name = inner.name
        self.folder = Path(folder)
        self.computed = 0  # frames the model ran on in this process
        self.read = 0  # frames read from the cache

    def mask(self, name: str, rgb: Optional[np.ndarray] = None, shape: Optional[tuple[int, int]] = None):
        path = self.folder / f"{name}.png"
        if path.is_file():
            m = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            if m is not None and m.ndim == 2 and (shape is None or tuple(m.shape) == tuple(shape)):
                self.read += 1
                return m > 127
        m = self.inner.mask(name, rgb, shape)
        if m is None:
            return None
        self.computed += 1
        self.folder.mkdir(parents=True, exist_ok=True)
        if not (self.folder / "prior.json").is_file():
            write_text_atomic(self.folder / "prior.json", json.dumps(
                {"provider": self.inner.name, "model": str(getattr(self.inner, "model_path", "")),
                 "threshold": getattr(self.inner, "threshold", None)}, indent=2) + "\n")
        ok, png = cv2.imencode(".png", np.where(m, 255, 0).astype(np.uint8))
        if not ok:
            raise OSError(f"could not encode the cached mask {path}")
        write_bytes_atomic(path, png.tobytes())
        return m
