"""Synthetic dynamic RGB-D sequences with full ground truth (TUM layout), generated on the CPU.

Public API::

    ensure_sequence(preset, seed=0, num_frames=-1, cache_dir="~/.cache/dgslam", overrides=()) -> Path
    load_preset(preset, overrides=()) -> SyntheticPreset
    generate_sequence(cfg, out_dir, overwrite=False, progress=True) -> Path
"""
from dgslam.data.synthetic.cache import ensure_sequence, sequence_key
from dgslam.data.synthetic.config import SyntheticPreset
from dgslam.data.synthetic.generate import GENERATOR_VERSION, build_world, frame_images, generate_sequence, render_view
from dgslam.data.synthetic.preset import PRESET_DIR, load_preset

__all__ = [
    "ensure_sequence",
    "sequence_key",
    "SyntheticPreset",
    "GENERATOR_VERSION",
    "PRESET_DIR",
    "build_world",
    "frame_images",
    "generate_sequence",
    "load_preset",
    "render_view",
]
