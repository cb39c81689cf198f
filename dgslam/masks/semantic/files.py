"""Semantic priors read from files: ``precomputed`` label maps / binary masks and the generator's ``synthetic`` masks.

A mask file is matched to a colour frame by file stem: frame ``rgb/1341846313.553992.png`` takes
``<folder>/1341846313.553992.png`` (or ``.npy``). Formats:

* ``labels``: one class id per pixel, as users of the official OneFormer / Mask2Former code save
  ``sem_seg.argmax(0)``: an 8- or 16-bit single-channel PNG or an integer ``.npy`` array. Pixels whose
  id is in ``dynamic_labels`` are dynamic (ADE20K's 0-based ids: person = 12). Colourised
  visualisations are not label maps and are refused (3 channels).
* ``binary``: 8-bit masks, 0 = static, 255 = dynamic (values > 127 count as dynamic); ``.npy`` bool
  arrays are accepted too.
"""
from __future__ import annotations

import warnings
from pathlib import Path
from typing import Iterable, Literal, Optional

import cv2
import numpy as np

from dgslam.masks.semantic.base import SemanticProvider

MASK_SUFFIXES = (".png", ".npy")


class MaskFileError(ValueError):
    """A missing, unreadable or mis-sized mask file; the message names the file."""


def read_mask_file(path: Path, fmt: Literal["labels", "binary"], dynamic_labels: Iterable[int] = (12,)) -> np.ndarray:
    """Read one mask file -> ``[H, W]`` bool (True = dynamic)."""
    path = Path(path)
    if path.suffix == ".npy":
        try:
            arr = np.load(path, allow_pickle=False)
        except Exception as e:  # noqa: BLE001 - any read failure is reported with the file
            raise MaskFileError(f"{path}: cannot read mask: {e}") from None
    else:
        arr = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if arr is None:
            raise MaskFileError(f"{path}: cannot read mask image")
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[..., 0]
    if arr.ndim != 2:
        raise MaskFileError(f"{path}: a mask must be one channel [H, W], got shape {list(arr.shape)} (a colourised visualisation?)")
    if fmt == "binary":
        return arr > 127 if arr.dtype != np.bool_ else arr.copy()
    if fmt == "labels":
        if not np.issubdtype(arr.dtype, np.integer):
            raise MaskFileError(f"{path}: a label map must hold integer ids, got dtype {arr.dtype}")
        return np.isin(arr, np.asarray(list(dynamic_labels), dtype=np.int64))
    raise ValueError(f"masks.semantic.format = {fmt!r}: expected 'labels' or 'binary'")


class FileMaskProvider(SemanticProvider):
    """Masks from a folder, matched to frames by file stem.

    Args:
        folder: the folder of mask files.
        fmt: "labels" or "binary".
        dynamic_labels: label ids that are dynamic (fmt="labels").
        missing: "error" raises on a frame without a file; "warn" warns (once per frame) and
            returns an empty mask.
    """

    name = "precomputed"

    def __init__(self, folder: str | Path, fmt: Literal["labels", "binary"] = "binary",
                 dynamic_labels: Iterable[int] = (12,), missing: Literal["error", "warn"] = "error"):
        self.folder = Path(folder).expanduser()
        self.fmt = fmt
        self.dynamic_labels = tuple(int(x) for x in dynamic_labels)
        self.missing = missing
        if not self.folder.is_dir():
            raise MaskFileError(f"semantic mask folder not found: {self.folder} (masks.semantic.folder); "
                                f"masks.semantic.provider=auto runs without it (depth-warp masks alone), or write "
                                f"the masks with scripts/precompute_masks.py")
        self._index: dict[str, Path] = {}
        for p in sorted(self.folder.iterdir()):
            if p.suffix in MASK_SUFFIXES and p.is_file():
                if p.stem in self._index:
                    raise MaskFileError(f"{self.folder}: two mask files for frame '{p.stem}': {self._index[p.stem].name}, {p.name}")
                self._index[p.stem] = p

    def __len__(self) -> int:
        return len(self._index)

    def path_for(self, name: str) -> Optional[Path]:
        return self._index.get(name)

    def mask(self, name: str, rgb: Optional[np.ndarray] = None, shape: Optional[tuple[int, int]] = None) -> Optional[np.ndarray]:
        if shape is None and rgb is not None:
            shape = tuple(rgb.shape[:2])
        path = self._index.get(name)
        if path is None:
            msg = f"no semantic mask for frame '{name}' in {self.folder} (looked for {name}.png / {name}.npy)"
            if self.missing == "error":
                raise MaskFileError(msg + "; set masks.semantic.missing=warn to use an empty mask")
            warnings.warn(msg + "; using an empty mask", stacklevel=2)
            if shape is None:
                raise MaskFileError(msg + " and no image shape to make an empty mask of")
            return np.zeros(shape, dtype=bool)
        m = read_mask_file(path, self.fmt, self.dynamic_labels)
        if shape is not None and tuple(m.shape) != tuple(shape):
            raise MaskFileError(f"{path}: mask is {m.shape[1]}x{m.shape[0]} (WxH) but frame '{name}' is {shape[1]}x{shape[0]}")
        return m


class SyntheticMaskProvider(FileMaskProvider):
    """``provider: synthetic``: the generator's ``<seq>/semantic_mask/*.png`` (8-bit, 255 = person)."""

    name = "synthetic"

    def __init__(self, sequence_dir: str | Path, missing: Literal["error", "warn"] = "error"):
        super().__init__(Path(sequence_dir) / "semantic_mask", "binary", (), missing)
