"""Run a semantic provider over a sequence's colour frames and write the ``precomputed`` binary format.

Output: one 8-bit PNG per colour frame, named by the colour file's stem, 0 = static, 255 = dynamic;
read back with ``masks.semantic.provider=precomputed masks.semantic.format=binary
masks.semantic.folder=<the output folder>``.
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import cv2
import numpy as np
from tqdm import tqdm

from dgslam.masks.semantic.base import SemanticProvider
from dgslam.utils.image_io import write_image_atomic


def list_colour_frames(seq_dir: str | Path) -> list[Path]:
    """Colour images of a sequence: ``rgb.txt`` entries (TUM/BONN layout), else ``rgb/*.png``, else ``*.png``."""
    seq = Path(seq_dir)
    if not seq.is_dir():
        raise FileNotFoundError(f"sequence folder not found: {seq}")
    listing = seq / "rgb.txt"
    if listing.is_file():
        out = []
        for n, line in enumerate(listing.read_text().splitlines(), 1):
            parts = line.split()
            if not parts or parts[0].startswith("#"):
                continue
            if len(parts) < 2:
                raise ValueError(f"{listing}:{n}: expected 'timestamp filename', got {line!r}")
            out.append(seq / parts[1])
    elif (seq / "rgb").is_dir():
        out = sorted((seq / "rgb").glob("*.png")) + sorted((seq / "rgb").glob("*.jpg"))
    else:
        out = sorted(seq.glob("*.png")) + sorted(seq.glob("*.jpg"))
    if not out:
        raise FileNotFoundError(f"{seq}: no colour frames (no rgb.txt, rgb/*.png or *.png)")
    return out


def precompute_semantic(seq_dir: str | Path, provider: SemanticProvider, out_dir: str | Path,
                        limit: Optional[int] = None, progress: bool = True) -> list[Path]:
    """Write ``out_dir/<stem>.png`` (0/255) for each colour frame of ``seq_dir``; returns the written paths."""
    frames = list_colour_frames(seq_dir)[: limit if limit else None]
    out_dir = Path(out_dir)
    written = []
    for path in tqdm(frames, desc=f"{provider.name} masks", disable=not progress):
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise FileNotFoundError(f"cannot read colour frame {path}")
        rgb = np.ascontiguousarray(bgr[:, :, ::-1])
        m = provider.mask(path.stem, rgb, rgb.shape[:2])
        if m is None:
            m = np.zeros(rgb.shape[:2], dtype=bool)
        dst = out_dir / f"{path.stem}.png"
        write_image_atomic(dst, m.astype(np.uint8) * 255)
        written.append(dst)
    return written
