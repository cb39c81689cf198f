"""The CPU rasterizer built at install time (setup.py) is what a process uses, with no compile on import; a stale
build is refused; without it the just-in-time build is the fallback."""
from __future__ import annotations

import importlib.util
import subprocess
import sys
import textwrap

import pytest

from dgslam.render import cpu_kernel

INSTALLED = importlib.util.find_spec(cpu_kernel.INSTALLED_MODULE) is not None


@pytest.mark.skipif(not INSTALLED, reason="the package was installed without the build (pip install without "
                    "--no-build-isolation, or no compiler): the kernel is built just in time")
def test_installed_build_is_used_without_compiling():
    # a fresh process in which any just-in-time compile would fail loudly
    code = textwrap.dedent("""
        import dgslam, torch
        import torch.utils.cpp_extension as ce
        def no_compile(*a, **k):
            raise AssertionError("cpp_extension.load called")
        ce.load = no_compile
        from dgslam.render import cpu_kernel
        from dgslam.render.render import resolve_backend
        assert resolve_backend("auto", torch.device("cpu")) == "cpu"
        print(cpu_kernel.kernel_origin(), cpu_kernel.load_kernel().__name__)
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["installed", cpu_kernel.INSTALLED_MODULE]


@pytest.mark.skipif(not INSTALLED, reason="the package was installed without the build")
def test_installed_build_matches_the_source():
    mod = importlib.import_module(cpu_kernel.INSTALLED_MODULE)
    assert mod.source_sha256 == cpu_kernel.source_sha256()


def test_stale_build_is_refused(monkeypatch):
    class Stale:
        __file__ = "stale.so"
        source_sha256 = "0" * 64

    monkeypatch.setattr(cpu_kernel.importlib, "import_module", lambda name: Stale)
    with pytest.warns(RuntimeWarning, match="another version"):
        assert cpu_kernel._installed() is None


def test_jit_build_is_the_fallback(monkeypatch):
    sentinel = object()
    cpu_kernel._load.cache_clear()
    monkeypatch.setattr(cpu_kernel, "_installed", lambda: None)
    monkeypatch.setattr(cpu_kernel, "_jit", lambda: sentinel)
    try:
        assert cpu_kernel.load_kernel() is sentinel and cpu_kernel.kernel_origin() == "jit"
        monkeypatch.setenv("DGSLAM_KERNEL", "installed")
        cpu_kernel._load.cache_clear()
        with pytest.raises(RuntimeError, match="DGSLAM_KERNEL=installed"):
            cpu_kernel.load_kernel()
    finally:
        cpu_kernel._load.cache_clear()  # the next user loads the real kernel again
