"""Adam state surgery: replace a parameter by a row-subset or a row-extension of itself.

When Gaussians are added or pruned, each parameter tensor is replaced by a new one with a
different number of rows. The attached ``torch.optim.Adam`` keys its state by the parameter
object, so the state has to follow: the moments (``exp_avg``, ``exp_avg_sq``, and
``max_exp_avg_sq`` with amsgrad) of kept rows survive, appended rows start at zero. The
per-parameter ``step`` counter is kept as it is (as in 3DGS): it is shared by all rows of a
tensor, so new rows get the bias correction of the tensor's current step.
"""
from __future__ import annotations

from typing import Callable

import torch

Tensor = torch.Tensor

_ROW_STATES = ("exp_avg", "exp_avg_sq", "max_exp_avg_sq")


def replace_param(
    optimizer: torch.optim.Optimizer | None,
    old: torch.nn.Parameter,
    new: torch.nn.Parameter,
    transform: Callable[[Tensor], Tensor],
) -> None:
    """Point ``optimizer`` at ``new`` instead of ``old``; per-row state tensors go through ``transform``.

    ``transform`` maps a state tensor shaped like ``old`` ``[N, ...]`` to one shaped like ``new``
    ``[M, ...]`` (e.g. row selection, or concatenation of zero rows). Does nothing when
    ``optimizer`` is None or does not hold ``old``.
    """
    if optimizer is None:
        return
    for group in optimizer.param_groups:
        for i, p in enumerate(group["params"]):
            if p is not old:
                continue
            group["params"][i] = new
            state = optimizer.state.pop(old, None)
            if state is not None:
                new_state = {}
                for k, v in state.items():
                    if k in _ROW_STATES and torch.is_tensor(v) and v.shape == old.shape:
                        new_state[k] = transform(v).contiguous()
                    else:
                        new_state[k] = v  # 'step' and anything else per-tensor
                optimizer.state[new] = new_state
            return


def select_rows(mask_or_index: Tensor) -> Callable[[Tensor], Tensor]:
    """A ``transform`` keeping the rows selected by a bool mask ``[N]`` or an index ``[M]``."""
    return lambda v: v[mask_or_index]


def append_zero_rows(n_new: int) -> Callable[[Tensor], Tensor]:
    """A ``transform`` appending ``n_new`` zero rows."""
    return lambda v: torch.cat([v, v.new_zeros((n_new,) + tuple(v.shape[1:]))], 0)
