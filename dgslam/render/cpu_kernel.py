"""Build, load and call the C++/OpenMP rasterizer kernel (``dgslam/render/csrc/rasterize_cpu.cpp``).

The extension is compiled on first use with :func:`torch.utils.cpp_extension.load` into
``$DGSLAM_EXT_DIR`` or ``~/.cache/dgslam/torch_extensions`` (rebuilt only when the source changes). If no compiler
is available or the build fails, :func:`cpu_kernel_available` returns ``False`` after ONE warning and
:func:`dgslam.render.rasterize.rasterize` falls back to the pure-torch backend.
"""
from __future__ import annotations

import functools
import os
import platform
import warnings
from pathlib import Path

import torch

Tensor = torch.Tensor

_SRC = Path(__file__).resolve().parent / "csrc" / "rasterize_cpu.cpp"
_EXT_NAME = "dgslam_rasterize_cpu"


def build_directory() -> Path:
    """Where the compiled extension is cached."""
    root = os.environ.get("DGSLAM_EXT_DIR")
    d = Path(root) if root else Path.home() / ".cache" / "dgslam" / "torch_extensions"
    d = d / f"{_EXT_NAME}_torch{torch.__version__.replace('+', '_')}"
    d.mkdir(parents=True, exist_ok=True)
    return d


def _cflags() -> list[str]:
    flags = ["-O3", "-std=c++17", "-fopenmp", "-ffp-contract=off"]
    # -march=native is only safe when the cache is not shared between machines; opt out with DGSLAM_NO_NATIVE=1.
    if platform.machine() in ("x86_64", "AMD64") and not os.environ.get("DGSLAM_NO_NATIVE"):
        flags.append("-march=native")
    return flags


@functools.lru_cache(maxsize=None)
def load_kernel():
    """The compiled extension module, or ``None`` (after one warning) when it cannot be built."""
    try:
        from torch.utils import cpp_extension

        if not _SRC.exists():
            raise FileNotFoundError(f"kernel source {_SRC} is missing")
        return cpp_extension.load(
            name=_EXT_NAME,
            sources=[str(_SRC)],
            extra_cflags=_cflags(),
            extra_ldflags=["-fopenmp"],
            build_directory=str(build_directory()),
            verbose=False,
        )
    except Exception as e:  # noqa: BLE001 -- any build failure means: use the torch fallback
        warnings.warn(
            f"dgslam: the C++ CPU rasterizer could not be built ({type(e).__name__}: {str(e).strip()[:500]}); "
            "falling back to the (much slower) pure-torch rasterizer. Install a C++ compiler (g++) with OpenMP "
            "to enable render.backend=cpu.",
            RuntimeWarning,
            stacklevel=2,
        )
        return None


def cpu_kernel_available() -> bool:
    """True when the compiled CPU rasterizer can be used (builds it on first call)."""
    return load_kernel() is not None
