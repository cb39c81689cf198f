"""Semantic priors M_sg (paper eq. (7)), chosen by ``masks.semantic.provider``.

``make_semantic_provider(cfg, sequence_dir)`` builds one of:

* ``none``: no prior;
* ``auto``: ``precomputed`` when the sequence has the mask folder (``masks.semantic.folder``), else ``mediapipe``
  when its runtime and model are set up (``scripts/setup_mediapipe.sh``), else none; one warning line says which
  and how to add one (:func:`resolve_auto`);
* ``precomputed``: label maps or binary masks in ``<sequence>/<folder>`` (:mod:`.files`);
* ``synthetic``: the generator's ``<sequence>/semantic_mask/`` (255 = person);
* ``mediapipe``: MediaPipe's person segmenter run with LiteRT (optional, :mod:`.mediapipe`).
"""
from __future__ import annotations

import dataclasses
import logging
from pathlib import Path
from typing import Callable, Optional

from dgslam.masks.config import SemanticConfig
from dgslam.masks.semantic.base import NoSemantic, SemanticProvider
from dgslam.masks.semantic.files import FileMaskProvider, MaskFileError, SyntheticMaskProvider, read_mask_file
from dgslam.masks.semantic.mediapipe import MediapipePersonProvider, litert_available

__all__ = [
    "SemanticProvider", "NoSemantic", "FileMaskProvider", "SyntheticMaskProvider", "MaskFileError",
    "read_mask_file", "make_semantic_provider", "resolve_auto",
]

log = logging.getLogger("dgslam.masks")
HOW_TO_ADD = ("add one with `python scripts/precompute_masks.py ...` (binary masks in <sequence>/semantic_mask/), "
              "OneFormer label maps (masks.semantic.format=labels), or `bash scripts/setup_mediapipe.sh` (the person "
              "segmenter); masks.semantic.provider=none silences this")


def _mask_folder(cfg: SemanticConfig, sequence_dir) -> Path:
    folder = Path(cfg.folder).expanduser()
    return folder if folder.is_absolute() else Path(sequence_dir) / folder


def resolve_auto(cfg: SemanticConfig, sequence_dir: Optional[str | Path]) -> tuple[str, str]:
    """``provider: auto`` -> (the provider that will run, the line saying why)."""
    if sequence_dir is not None:
        folder = _mask_folder(cfg, sequence_dir)
        if folder.is_dir() and any(folder.iterdir()):
            return "precomputed", f"semantic prior: precomputed masks in {folder}"

    model = Path(cfg.mediapipe_model).expanduser()
    if model.is_file() and litert_available():
        return "mediapipe", f"semantic prior: the person segmenter ({model}); no mask folder in the sequence"
    where = _mask_folder(cfg, sequence_dir) if sequence_dir is not None else cfg.folder
    return "none", (f"semantic prior: none (no {where} and the person segmenter is not set up): motion masks from "
                    f"the depth warp alone; {HOW_TO_ADD}")


def make_semantic_provider(cfg: SemanticConfig, sequence_dir: Optional[str | Path] = None,
                           say: Optional[Callable[[str], None]] = None) -> SemanticProvider:
    """Build the provider named by ``cfg.provider`` for the sequence in ``sequence_dir``. ``auto`` logs the line
    saying which provider it chose, and hands it to ``say`` too (``dgslam run`` prints it)."""
    if cfg.provider == "auto":
        chosen, why = resolve_auto(cfg, sequence_dir)
        (log.info if chosen != "none" else log.warning)(why)
        if say is not None:
            say(why)
        return make_semantic_provider(dataclasses.replace(cfg, provider=chosen), sequence_dir)
    if cfg.provider == "none":
        return NoSemantic()
    if cfg.provider in ("precomputed", "synthetic") and sequence_dir is None:
        raise ValueError(f"masks.semantic.provider = {cfg.provider}: needs the sequence folder")
    if cfg.provider == "precomputed":
        return FileMaskProvider(_mask_folder(cfg, sequence_dir), cfg.format, cfg.dynamic_labels, cfg.missing)
    if cfg.provider == "synthetic":
        return SyntheticMaskProvider(sequence_dir, cfg.missing)
    if cfg.provider == "mediapipe":
        return MediapipePersonProvider(cfg.mediapipe_model, cfg.mediapipe_threshold)
    raise ValueError(f"masks.semantic.provider = {cfg.provider!r}: expected none|auto|precomputed|synthetic|mediapipe")
