"""The Gaussian map: the optimisable parameters of N 3D Gaussians and their activations.

Raw parameters (each a leaf ``torch.nn.Parameter``, one Adam parameter group each, named as below):

* ``means``          ``[N, 3]``   world-frame centres, metres
* ``log_scales``     ``[N, 3]``   log of the standard deviations along the Gaussian's axes (log metres)
* ``quats``          ``[N, 4]``   rotation quaternion ``[qx, qy, qz, qw]`` (the project's xyzw order,
  as in ``dgslam.geometry.se3``; NOT the wxyz of 3DGS PLY files / gsplat, converted at those borders);
  stored unnormalised, normalised by :attr:`GaussianMap.rotations`
* ``opacity_logits`` ``[N]``      opacity before the sigmoid
* ``sh_dc``          ``[N, 1, 3]`` degree-0 SH coefficient per colour channel
* ``sh_rest``        ``[N, 15, 3]`` SH coefficients of degrees 1..3 (coefficient-major, channel last)

Activations: ``scales = exp(log_scales)``, ``opacities = sigmoid(opacity_logits)``,
``rotations = quats / |quats|``, ``sh = cat(sh_dc, sh_rest) [N, 16, 3]``.

Example::

    gmap = GaussianMap.from_points(points, rgb, scale=0.02, opacity=0.5, device=device)
    opt = gmap.make_optimizer({"means": 1e-3, "log_scales": 5e-3, "quats": 1e-3,
                               "opacity_logits": 5e-2, "sh_dc": 2.5e-3, "sh_rest": 1.25e-4})
    ...  # loss.backward(); opt.step()
    gmap.remove(gmap.opacities < 0.005)   # the optimizer's state follows
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Iterator, Mapping

import torch

from dgslam.gaussians import optim as _optim
from dgslam.gaussians.ply import read_ply, write_ply
from dgslam.gaussians.sh import rgb_to_sh_dc
from dgslam.utils.io import atomic_path

Tensor = torch.Tensor

PARAM_NAMES = ("means", "log_scales", "quats", "opacity_logits", "sh_dc", "sh_rest")
_TRAILING = {"means": (3,), "log_scales": (3,), "quats": (4,), "opacity_logits": (), "sh_dc": (1, 3), "sh_rest": (15, 3)}
_FORMAT_VERSION = 1


class GaussianMap:
    """N 3D Gaussians on one device (see the module docstring for parameters and conventions)."""

    def __init__(
        self,
        means: Tensor,
        log_scales: Tensor,
        quats: Tensor,
        opacity_logits: Tensor,
        sh_dc: Tensor,
        sh_rest: Tensor | None = None,
        device: torch.device | str | None = None,
        dtype: torch.dtype = torch.float32,
    ):
        """Wrap raw parameter tensors (copied to ``device``/``dtype``; ``sh_rest`` defaults to zeros)."""
        n = means.shape[0]
        if sh_rest is None:
            sh_rest = torch.zeros(n, 15, 3)
        device = torch.device(device) if device is not None else means.device
        raw = dict(
            means=means, log_scales=log_scales, quats=quats, opacity_logits=opacity_logits, sh_dc=sh_dc, sh_rest=sh_rest
        )
        _check_shapes(raw, n, "GaussianMap")
        self._params: dict[str, torch.nn.Parameter] = {
            k: torch.nn.Parameter(v.detach().to(device=device, dtype=dtype).clone().contiguous()) for k, v in raw.items()
        }
        self.optimizer: torch.optim.Optimizer | None = None

    # ------------------------------------------------------------------ construction
    @classmethod
    def empty(cls, device: torch.device | str | None = None, dtype: torch.dtype = torch.float32) -> "GaussianMap":
        """A map with no Gaussians."""
        z = torch.zeros
        return cls(z(0, 3), z(0, 3), z(0, 4), z(0), z(0, 1, 3), z(0, 15, 3), device=device, dtype=dtype)

    @classmethod
    def from_points(
        cls,
        points: Tensor,
        rgb: Tensor,
        scale: float | Tensor = 0.01,
        opacity: float | Tensor = 0.5,
        device: torch.device | str | None = None,
        dtype: torch.dtype = torch.float32,
    ) -> "GaussianMap":
        """Isotropic Gaussians at ``points [N, 3]`` (metres) with colours ``rgb [N, 3]`` in [0, 1].

        ``scale``: standard deviation in metres (scalar or ``[N]``); ``opacity`` in (0, 1) (scalar or ``[N]``).
        """
        return cls(**init_params(points, rgb, scale, opacity), device=device if device is not None else points.device, dtype=dtype)

    # ------------------------------------------------------------------ raw parameters
    def __len__(self) -> int:
        return self._params["means"].shape[0]

    @property
    def num_gaussians(self) -> int:
        return len(self)

    @property
    def device(self) -> torch.device:
        return self._params["means"].device

    @property
    def dtype(self) -> torch.dtype:
        return self._params["means"].dtype

    def param(self, name: str) -> torch.nn.Parameter:
        """The raw parameter ``name`` (one of :data:`PARAM_NAMES`)."""
        if name not in self._params:
            raise KeyError(f"unknown Gaussian parameter '{name}'; known: {PARAM_NAMES}")
        return self._params[name]

    def named_parameters(self) -> Iterator[tuple[str, torch.nn.Parameter]]:
        yield from self._params.items()

    def parameters(self) -> list[torch.nn.Parameter]:
        return list(self._params.values())

    means = property(lambda self: self._params["means"], doc="``[N, 3]`` centres (metres), raw parameter.")
    log_scales = property(lambda self: self._params["log_scales"], doc="``[N, 3]`` log standard deviations.")
    quats = property(lambda self: self._params["quats"], doc="``[N, 4]`` unnormalised xyzw quaternions.")
    opacity_logits = property(lambda self: self._params["opacity_logits"], doc="``[N]`` opacity logits.")
    sh_dc = property(lambda self: self._params["sh_dc"], doc="``[N, 1, 3]`` degree-0 SH.")
    sh_rest = property(lambda self: self._params["sh_rest"], doc="``[N, 15, 3]`` degree 1..3 SH.")

    # ------------------------------------------------------------------ activations
    @property
    def scales(self) -> Tensor:
        """``[N, 3]`` standard deviations (metres)."""
        return torch.exp(self._params["log_scales"])

    @property
    def opacities(self) -> Tensor:
        """``[N]`` opacities in (0, 1)."""
        return torch.sigmoid(self._params["opacity_logits"])

    @property
    def rotations(self) -> Tensor:
        """``[N, 4]`` unit quaternions ``[qx, qy, qz, qw]``."""
        q = self._params["quats"]
        return q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)

    @property
    def sh(self) -> Tensor:
        """``[N, 16, 3]`` SH coefficients (DC first)."""
        return torch.cat([self._params["sh_dc"], self._params["sh_rest"]], 1)

    # ------------------------------------------------------------------ optimizer
    def param_groups(self, lrs: Mapping[str, float]) -> list[dict]:
        """Adam parameter groups ``[{"params": [p], "lr": lr, "name": name}, ...]``.

        ``lrs`` must give a learning rate for every name in :data:`PARAM_NAMES`; a rate of 0
        still creates the group (so its state follows adds/removes) but leaves it fixed.
        """
        missing = [k for k in PARAM_NAMES if k not in lrs]
        unknown = [k for k in lrs if k not in PARAM_NAMES]
        if missing or unknown:
            raise KeyError(f"learning rates: missing {missing}, unknown {unknown}; expected {PARAM_NAMES}")
        return [{"params": [self._params[k]], "lr": float(lrs[k]), "name": k} for k in PARAM_NAMES]

    def make_optimizer(self, lrs: Mapping[str, float], eps: float = 1e-15, betas=(0.9, 0.999)) -> torch.optim.Adam:
        """Create an Adam over all parameters with named groups and attach it (see :meth:`attach_optimizer`).

        The fused implementation (one kernel over every group; same update rule, about 4x faster a step on a CPU for
        a map of 10^4 Gaussians) is used where this torch build has it for the map's device, else the per-tensor one.
        """
        try:
            opt = torch.optim.Adam(self.param_groups(lrs), lr=0.0, eps=eps, betas=betas, fused=True)
        except (RuntimeError, TypeError, ValueError):
            opt = torch.optim.Adam(self.param_groups(lrs), lr=0.0, eps=eps, betas=betas)
        self.attach_optimizer(opt)
        return opt

    def attach_optimizer(self, optimizer: torch.optim.Optimizer | None) -> None:
        """Keep ``optimizer``'s state consistent through :meth:`add` / :meth:`keep` / :meth:`remove`."""
        self.optimizer = optimizer

    def set_lr(self, name: str, lr: float) -> None:
        """Set the learning rate of the group ``name`` in the attached optimizer."""
        if self.optimizer is None:
            raise RuntimeError("no optimizer attached")
        for g in self.optimizer.param_groups:
            if g.get("name") == name:
                g["lr"] = float(lr)
                return
        raise KeyError(f"the attached optimizer has no group named '{name}'")

    # ------------------------------------------------------------------ add / remove
    def add(
        self,
        means: Tensor,
        log_scales: Tensor,
        quats: Tensor,
        opacity_logits: Tensor,
        sh_dc: Tensor,
        sh_rest: Tensor | None = None,
    ) -> None:
        """Append M Gaussians given by raw parameters (shapes as in the module docstring, leading M).

        New rows start with zero Adam moments; existing rows keep theirs.
        """
        m = means.shape[0]
        if sh_rest is None:
            sh_rest = torch.zeros(m, 15, 3)
        raw = dict(
            means=means, log_scales=log_scales, quats=quats, opacity_logits=opacity_logits, sh_dc=sh_dc, sh_rest=sh_rest
        )
        _check_shapes(raw, m, "GaussianMap.add")
        for k in PARAM_NAMES:
            old = self._params[k]
            new = torch.nn.Parameter(torch.cat([old.detach(), raw[k].detach().to(old.device, old.dtype)], 0))
            _optim.replace_param(self.optimizer, old, new, _optim.append_zero_rows(m))
            self._params[k] = new

    def add_points(self, points: Tensor, rgb: Tensor, scale: float | Tensor = 0.01, opacity: float | Tensor = 0.5) -> None:
        """Append isotropic Gaussians as in :meth:`from_points`."""
        self.add(**init_params(points, rgb, scale, opacity))

    def keep(self, mask: Tensor) -> None:
        """Keep only the Gaussians where ``mask [N]`` (bool) is True; Adam moments of kept rows survive."""
        mask = torch.as_tensor(mask, device=self.device)
        if mask.dtype != torch.bool or mask.shape != (len(self),):
            raise ValueError(f"GaussianMap.keep: need a bool mask of shape [{len(self)}], got {mask.dtype} {tuple(mask.shape)}")
        for k in PARAM_NAMES:
            old = self._params[k]
            new = torch.nn.Parameter(old.detach()[mask].contiguous())
            _optim.replace_param(self.optimizer, old, new, _optim.select_rows(mask))
            self._params[k] = new

    def remove(self, mask: Tensor) -> None:
        """Remove the Gaussians where ``mask [N]`` (bool) is True."""
        mask = torch.as_tensor(mask, device=self.device)
        self.keep(~mask)

    # ------------------------------------------------------------------ persistence
    def state_dict(self) -> dict:
        return {"format_version": _FORMAT_VERSION, "params": {k: v.detach().cpu() for k, v in self._params.items()}}

    def checkpoint_state(self) -> dict:
        """The parameters on their device and the attached optimiser's state (a run's checkpoint)."""
        return {"format_version": _FORMAT_VERSION, "params": {k: v.detach() for k, v in self._params.items()},
                "optimizer": None if self.optimizer is None else self.optimizer.state_dict()}

    @classmethod
    def from_checkpoint_state(cls, state: dict, lrs: Mapping[str, float], device: torch.device | str | None = None
                              ) -> "GaussianMap":
        """The map of :meth:`checkpoint_state`, with an Adam (:meth:`make_optimizer` with ``lrs``) in its saved state."""
        if state.get("format_version") != _FORMAT_VERSION:
            raise ValueError(f"Gaussian map state of format {state.get('format_version')}; this dgslam reads "
                             f"format {_FORMAT_VERSION}")
        params = state["params"]
        gmap = cls(**params, device=device if device is not None else params["means"].device,
                   dtype=params["means"].dtype)
        if state["optimizer"] is not None:
            gmap.make_optimizer(lrs).load_state_dict(state["optimizer"])
        return gmap

    def save(self, path: str | os.PathLike, include_optimizer: bool = False) -> None:
        """Write the parameters (and optionally the attached optimizer's state) to ``path`` atomically (torch.save)."""
        data = self.state_dict()
        if include_optimizer and self.optimizer is not None:
            data["optimizer"] = self.optimizer.state_dict()
        with atomic_path(path) as tmp:
            torch.save(data, tmp)

    @classmethod
    def load(
        cls, path: str | os.PathLike, device: torch.device | str | None = "cpu", dtype: torch.dtype = torch.float32
    ) -> "GaussianMap":
        """Read a map written by :meth:`save` (an optimizer state in it is in ``.loaded_optimizer_state``)."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"Gaussian map file not found: {path}")
        data = torch.load(path, map_location="cpu", weights_only=True)
        if not isinstance(data, dict) or data.get("format_version") != _FORMAT_VERSION:
            raise ValueError(f"{path}: not a dgslam Gaussian map (format_version {_FORMAT_VERSION})")
        missing = [k for k in PARAM_NAMES if k not in data["params"]]
        if missing:
            raise ValueError(f"{path}: missing parameters {missing}")
        gmap = cls(**data["params"], device=device, dtype=dtype)
        gmap.loaded_optimizer_state = data.get("optimizer")
        return gmap

    def export_ply(self, path: str | os.PathLike) -> None:
        """Write the standard 3DGS PLY (binary little-endian) atomically; see :mod:`dgslam.gaussians.ply`."""
        write_ply(path, {k: v.detach() for k, v in self._params.items()})

    @classmethod
    def import_ply(
        cls, path: str | os.PathLike, device: torch.device | str | None = "cpu", dtype: torch.dtype = torch.float32
    ) -> "GaussianMap":
        """Read a 3DGS PLY (any SH degree <= 3; missing higher coefficients are zero)."""
        return cls(**read_ply(path), device=device, dtype=dtype)

    # ------------------------------------------------------------------ misc
    def to(self, device: torch.device | str) -> "GaussianMap":
        """A copy on ``device`` (no optimizer attached)."""
        return GaussianMap(**{k: v.detach() for k, v in self._params.items()}, device=device, dtype=self.dtype)

    def clone(self) -> "GaussianMap":
        """A detached copy on the same device (no optimizer attached)."""
        return self.to(self.device)

    def __repr__(self) -> str:
        return f"GaussianMap(n={len(self)}, device={self.device}, dtype={self.dtype})"


def init_params(points: Tensor, rgb: Tensor, scale: float | Tensor = 0.01, opacity: float | Tensor = 0.5) -> dict[str, Tensor]:
    """Raw parameters of isotropic Gaussians (identity rotation, only the DC colour set)."""
    n = points.shape[0]
    dev, dt = points.device, points.dtype
    scale = torch.as_tensor(scale, dtype=dt, device=dev).expand(n)
    opacity = torch.as_tensor(opacity, dtype=dt, device=dev).expand(n).clamp(1e-6, 1 - 1e-6)
    quats = torch.zeros(n, 4, dtype=dt, device=dev)
    quats[:, 3] = 1.0
    return dict(
        means=points,
        log_scales=torch.log(scale)[:, None].expand(n, 3).clone(),
        quats=quats,
        opacity_logits=torch.logit(opacity),
        sh_dc=rgb_to_sh_dc(rgb.to(dt))[:, None, :],
        sh_rest=torch.zeros(n, 15, 3, dtype=dt, device=dev),
    )


def _check_shapes(raw: dict[str, Tensor], n: int, where: str) -> None:
    for k in PARAM_NAMES:
        want = (n,) + _TRAILING[k]
        if tuple(raw[k].shape) != want:
            raise ValueError(f"{where}: '{k}' must have shape {list(want)}, got {list(raw[k].shape)}")
