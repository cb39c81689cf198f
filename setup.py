"""Install-time build of the C++/OpenMP CPU rasterizer (``dgslam/render/csrc/rasterize_cpu.cpp``).

``pip install --no-build-isolation -e .`` (what ``scripts/setup.sh`` runs) compiles it with torch's C++ extension
tooling into ``dgslam/render/_rasterize_cpu*.so``, against the torch already installed. Without torch in the build
environment (plain ``pip install .`` with build isolation) or without a compiler the package installs without it,
and :mod:`dgslam.render.cpu_kernel` builds the kernel just in time on first use instead. The extension carries the
SHA-256 of the source it was built from; a stale build (the source changed since installing) is not used.
"""
import hashlib
import os
import platform
import sys
from pathlib import Path

from setuptools import setup

ROOT = Path(__file__).resolve().parent
SRC = "dgslam/render/csrc/rasterize_cpu.cpp"


def _extensions():
    if os.environ.get("DGSLAM_NO_BUILD"):
        return [], {}
    try:
        from torch.utils.cpp_extension import BuildExtension, CppExtension
    except ImportError:
        print("dgslam: torch is not importable in the build environment; the CPU rasterizer will be built just in "
              "time on first use (install with `pip install --no-build-isolation -e .` to build it now)",
              file=sys.stderr)
        return [], {}
    digest = hashlib.sha256((ROOT / SRC).read_bytes()).hexdigest()
    cflags = ["-O3", "-fopenmp", "-ffp-contract=off", f'-DDGSLAM_SOURCE_SHA256="{digest}"']
    if platform.machine() in ("x86_64", "AMD64") and not os.environ.get("DGSLAM_NO_NATIVE"):
        cflags.append("-march=native")
    ext = CppExtension("dgslam.render._rasterize_cpu", [SRC], extra_compile_args=cflags, extra_link_args=["-fopenmp"])

    class Build(BuildExtension):
        """A failed compile leaves the package installable (the just-in-time build is the fallback)."""

        def run(self):
            try:
                super().run()
            except Exception as e:  # noqa: BLE001
                print(f"dgslam: the CPU rasterizer could not be built at install time ({e}); it will be built just "
                      "in time on first use", file=sys.stderr)

    return [ext], {"build_ext": Build.with_options(use_ninja=True)}


ext_modules, cmdclass = _extensions()
setup(ext_modules=ext_modules, cmdclass=cmdclass)
