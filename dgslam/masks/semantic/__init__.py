"""Semantic priors M_sg (paper eq. 6), chosen by ``masks.semantic.provider``.

``make_semantic_provider(cfg, sequence_dir)`` builds one of:

* ``none``: no prior;
* ``precomputed``: label maps or binary masks in ``<sequence>/<folder>`` (:mod:`.files`);
* ``synthetic``: the generator's ``<sequence>/semantic_mask/`` (255 = person);
* ``mediapipe``: MediaPipe's person segmenter run with LiteRT (optional, :mod:`.mediapipe`).
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional

from dgslam.masks.config import SemanticConfig
from dgslam.masks.semantic.base import NoSemantic, SemanticProvider
from dgslam.masks.semantic.files import FileMaskProvider, MaskFileError, SyntheticMaskProvider, read_mask_file

__all__ = [
    "SemanticProvider", "NoSemantic", "FileMaskProvider", "SyntheticMaskProvider", "MaskFileError",
    "read_mask_file", "make_semantic_provider",
]


def make_semantic_provider(cfg: SemanticConfig, sequence_dir: Optional[str | Path] = None) -> SemanticProvider:
    """Build the provider named by ``cfg.provider`` for the sequence in ``sequence_dir``."""
    if cfg.provider == "none":
        return NoSemantic()
    if cfg.provider in ("precomputed", "synthetic") and sequence_dir is None:
        raise ValueError(f"masks.semantic.provider = {cfg.provider}: needs the sequence folder")
    if cfg.provider == "precomputed":
        folder = Path(cfg.folder).expanduser()
        if not folder.is_absolute():
            folder = Path(sequence_dir) / folder
        return FileMaskProvider(folder, cfg.format, cfg.dynamic_labels, cfg.missing)
    if cfg.provider == "synthetic":
        return SyntheticMaskProvider(sequence_dir, cfg.missing)
    if cfg.provider == "mediapipe":
        from dgslam.masks.semantic.mediapipe import MediapipePersonProvider

        return MediapipePersonProvider(cfg.mediapipe_model, cfg.mediapipe_threshold)
    raise ValueError(f"masks.semantic.provider = {cfg.provider!r}: expected none|precomputed|synthetic|mediapipe")
