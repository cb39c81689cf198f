"""The flow update operators of the front end (:mod:`.base`: the protocol) and the factory that picks one."""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import torch

from dgslam.frontend.operators.base import FlowRevision, SharesFrames, UpdateOperator
from dgslam.frontend.operators.classical import ClassicalUpdate
from dgslam.frontend.operators.droid import DroidUpdate

if TYPE_CHECKING:
    from dgslam.frontend.config import FrontendConfig

__all__ = ["ClassicalUpdate", "DroidUpdate", "FlowRevision", "SharesFrames", "UpdateOperator",
           "WeightsNotFoundError", "make_update_operator"]


class WeightsNotFoundError(FileNotFoundError):
    """``frontend.weights`` names no file (a user error: the command line says so in one line)."""


def make_update_operator(cfg: "FrontendConfig", device: torch.device) -> UpdateOperator:
    """The DROID network when ``cfg.weights`` is set, else the weight-free classical operator."""
    if cfg.weights:
        path = Path(cfg.weights).expanduser()
        if not path.is_file():
            raise WeightsNotFoundError(f"frontend.weights: checkpoint not found: {path} (give the path of droid.pth or "
                                       f"of a model from scripts/train_update.py, or leave the key empty for the "
                                       f"weight-free classical flow)")
        return DroidUpdate.from_checkpoint(cfg, path, device)
    return ClassicalUpdate(cfg, device)
