"""Config of what a run writes (section ``output``)."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass
class OutputConfig:
    dir: str = "output/run"  # output folder; scripts' --out overrides it
