"""Load and call the C++/OpenMP rasterizer kernel (``dgslam/render/csrc/rasterize_cpu.cpp``).

Where the compiled kernel comes from, in order (:func:`kernel_origin` says which one a process uses):

1. ``installed``: the extension ``dgslam.render._rasterize_cpu`` built when the package was installed
   (``setup.py``; ``scripts/setup.sh`` runs ``pip install --no-build-isolation -e .``), used when it was built from
   the current source (its ``source_sha256`` matches the file; a stale build is skipped with a warning);
2. ``jit``: compiled on first use with :func:`torch.utils.cpp_extension.load` into ``$DGSLAM_EXT_DIR`` or
   ``~/.cache/dgslam/torch_extensions`` (rebuilt only when the source changes; about 40 s the first time);
3. ``none``: no compiler or the build failed: :func:`cpu_kernel_available` returns ``False`` after ONE warning and
   :func:`dgslam.render.rasterize.rasterize` falls back to the pure-torch backend.

``DGSLAM_KERNEL=jit`` skips the installed build (``installed`` refuses the just-in-time fallback).
"""
from __future__ import annotations

import functools
import hashlib
import importlib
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
    flags = ["-O3", "-fopenmp", "-ffp-contract=off"]
    # -march=native is only safe when the cache is not shared between machines; opt out with DGSLAM_NO_NATIVE=1.
    if platform.machine() in ("x86_64", "AMD64") and not os.environ.get("DGSLAM_NO_NATIVE"):
        flags.append("-march=native")
    return flags


INSTALLED_MODULE = "dgslam.render._rasterize_cpu"


def source_sha256() -> str:
    """SHA-256 of the kernel source (what an installed build must have been made from)."""
    return hashlib.sha256(_SRC.read_bytes()).hexdigest()


def _installed():
    """The install-time build, or ``None`` when there is none or it is stale (one warning)."""
    try:
        mod = importlib.import_module(INSTALLED_MODULE)
    except ImportError:
        return None
    built = getattr(mod, "source_sha256", "")
    if _SRC.exists() and built != source_sha256():
        warnings.warn(
            f"dgslam: the installed CPU rasterizer ({mod.__file__}) was built from another version of {_SRC.name}; "
            "building it just in time instead (re-run `bash scripts/setup.sh` or "
            "`pip install --no-build-isolation -e .` to rebuild it at install time)",
            RuntimeWarning,
            stacklevel=3,
        )
        return None
    return mod


@functools.lru_cache(maxsize=None)
def _load():
    """``(module or None, origin)``; see the module docstring."""
    mode = os.environ.get("DGSLAM_KERNEL", "auto")
    if mode not in ("auto", "installed", "jit"):
        raise ValueError(f"DGSLAM_KERNEL={mode!r}: expected auto, installed or jit")
    if mode != "jit":
        mod = _installed()
        if mod is not None:
            return mod, "installed"
        if mode == "installed":
            raise RuntimeError(f"DGSLAM_KERNEL=installed but {INSTALLED_MODULE} is missing or stale; "
                               "run `pip install --no-build-isolation -e .`")
    mod = _jit()
    return mod, ("none" if mod is None else "jit")


def load_kernel():
    """The compiled extension module, or ``None`` (after one warning) when it cannot be built."""
    return _load()[0]


def kernel_origin() -> str:
    """``installed``, ``jit`` or ``none``: where this process's CPU kernel comes from (loads it)."""
    return _load()[1]


def _jit():
    """Compile (or reuse the cached build of) the kernel with torch's just-in-time extension loader."""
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


class _RasterizeCPU(torch.autograd.Function):
    """Autograd wrapper: C++ forward, hand-written C++ backward (background gradient computed here)."""

    @staticmethod
    def forward(ctx, means2d, conics, colors, opacities, depths, background, radii, width, height, poison):
        ext = load_kernel()
        color, dsum, acc, t_final, last, tile_offsets, tile_ids = ext.forward(
            means2d, conics, colors, opacities, depths, radii, background, width, height, poison
        )
        ctx.save_for_backward(means2d, conics, colors, opacities, depths, background, radii)
        ctx.extra = (t_final, last, tile_offsets, tile_ids)
        ctx.size = (width, height)
        ctx.poison = poison
        return color, dsum, acc

    @staticmethod
    def backward(ctx, g_color, g_dsum, g_alpha):
        means2d, conics, colors, opacities, depths, background, radii = ctx.saved_tensors
        t_final, last, tile_offsets, tile_ids = ctx.extra
        width, height = ctx.size
        f = lambda g, shape: (torch.zeros(shape) if g is None else g.to(torch.float32).contiguous())  # noqa: E731
        g_color = f(g_color, (3, height, width))
        g_dsum = f(g_dsum, (height, width))
        g_alpha = f(g_alpha, (height, width))
        gm, gq, gc, go, gz = load_kernel().backward(
            means2d, conics, colors, opacities, depths, radii, background, width, height,
            tile_offsets, tile_ids, t_final, last, g_color, g_dsum, g_alpha, ctx.poison,
        )
        g_bg = (g_color * t_final[None]).sum(dim=(1, 2)) if ctx.needs_input_grad[5] else None
        return gm, gq, gc, go, gz, g_bg, None, None, None, None


def rasterize_cpu(
    means2d: Tensor,
    conics: Tensor,
    colors: Tensor,
    opacities: Tensor,
    depths: Tensor,
    radii: Tensor,
    width: int,
    height: int,
    background: Tensor,
    poison: bool = False,
) -> tuple[Tensor, Tensor, Tensor]:
    """The compiled CPU rasterizer (see :func:`dgslam.render.rasterize.rasterize`), float32 on the CPU.

    Inputs of other float dtypes are cast to float32 (gradients flow back through the cast); outputs are float32.
    ``poison`` (debug) pre-fills every output and gradient buffer with NaN to prove the kernel writes all of it.
    """
    for name, t in (("means2d", means2d), ("conics", conics), ("colors", colors), ("opacities", opacities),
                    ("depths", depths), ("background", background), ("radii", radii)):
        if t.device.type != "cpu":
            raise ValueError(f"rasterize(backend='cpu'): {name} is on {t.device}; the CPU kernel needs CPU tensors "
                             "(use backend='torch' or 'gsplat' on other devices)")
    c = lambda t: t.to(torch.float32).contiguous()  # noqa: E731
    return _RasterizeCPU.apply(
        c(means2d), c(conics), c(colors), c(opacities), c(depths), c(background),
        radii.to(torch.int32).contiguous(), int(width), int(height), bool(poison),
    )
