"""Generate-on-first-use cache of synthetic sequences (``ensure_sequence``)."""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path

from dgslam.config import to_dict
from dgslam.data.synthetic.generate import GENERATOR_VERSION, write_sequence
from dgslam.data.synthetic.preset import load_preset

COMPLETE_MARKER = "manifest.json"  # written last; its presence in a renamed folder means complete


def sequence_key(cfg) -> str:
    """``<name>_s<seed>_n<frames>_<hash>``: hash over the resolved preset and the generator version."""
    blob = json.dumps({"config": to_dict(cfg), "version": GENERATOR_VERSION}, sort_keys=True)
    h = hashlib.sha256(blob.encode()).hexdigest()[:12]
    return f"{cfg.name}_s{cfg.seed}_n{cfg.num_frames}_{h}"


def ensure_sequence(preset: str, seed: int = 0, num_frames: int = -1, cache_dir: str = "~/.cache/dgslam", overrides: list[str] = ()) -> Path:
    """Folder of the synthetic sequence ``preset`` (name or YAML path) with ``seed``, generating it if needed.

    The sequence lives in ``cache_dir/synthetic/<name>_s<seed>_n<frames>_<hash>``; it is rendered into
    a temporary folder and renamed when complete, so an interrupted run never leaves a folder that
    looks complete. ``num_frames = -1`` keeps the preset's count. ``overrides`` are ``key.sub=value``
    strings applied after ``seed`` and ``num_frames``.
    """
    ov = [f"seed={int(seed)}"] + ([f"num_frames={int(num_frames)}"] if num_frames is not None and num_frames >= 0 else []) + list(overrides)
    cfg = load_preset(preset, ov)
    root = Path(cache_dir).expanduser() / "synthetic"
    final = root / sequence_key(cfg)
    if (final / COMPLETE_MARKER).is_file():
        return final
    root.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=root, prefix=f".{final.name}.tmp-"))
    try:
        write_sequence(cfg, tmp, progress=True)
        try:
            os.replace(tmp, final)
        except OSError:
            if not (final / COMPLETE_MARKER).is_file():  # a stale incomplete folder: replace it
                shutil.rmtree(final, ignore_errors=True)
                os.replace(tmp, final)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return final
