"""Command-line plumbing shared by the scripts: ``key.sub=value`` overrides and device choice."""
from __future__ import annotations

import argparse

import torch


def add_override_argument(ap: argparse.ArgumentParser, dest: str = "overrides") -> None:
    """Positional ``key.sub=value`` overrides after the config path."""
    ap.add_argument(dest, nargs="*", metavar="key.sub=value", help="config overrides, e.g. tracking.iters=30")


def resolve_device(name: str) -> torch.device:
    """``auto`` -> cuda when available, else cpu; ``cpu`` / ``cuda`` as given."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("device=cuda was asked for, but torch sees no CUDA device")
    return torch.device(name)
