#!/usr/bin/env bash
# Create (or reuse) the project's virtual environment in .venv and install dgslam into it.
# Usage: bash scripts/setup.sh        # the package
#        bash scripts/setup.sh test   # the package and the test tools (pytest, evo)
# torch is installed first, pinned, so that no multi-GB CUDA build is pulled in on a CPU machine.
# On a CUDA machine, install the CUDA torch build you want first, then `pip install -e ".[cuda]"`.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
pip_q() { .venv/bin/python -m pip install -q --disable-pip-version-check "$@" 2>&1 | grep -v "^WARNING: Location" || true; }
.venv/bin/python -c "import torch" 2>/dev/null || pip_q "torch==${DGSLAM_TORCH:-2.13.0}"
extra=""
[ "${1:-}" = "test" ] && extra="[test]"
# --no-build-isolation: setup.py compiles the CPU rasterizer against the torch installed above (a build in an
# isolated environment would have no torch, and would skip it: the kernel is then built just in time on first use)
pip_q --no-build-isolation -e ".${extra}"
.venv/bin/python -c "import dgslam, torch; print('dgslam', dgslam.__version__, 'torch', torch.__version__)"
