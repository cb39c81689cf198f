#!/usr/bin/env bash
# Optional: the `mediapipe` semantic provider (masks.semantic.provider=mediapipe).
#
# MediaPipe's person segmenter ships its model only inside the mediapipe 0.10.21 wheel, but
# mediapipe itself pins numpy<2 and brings opencv-contrib, which clash with this project's
# numpy 2 and opencv-python-headless. So we do not install it: we fetch that wheel with
# `pip download --no-deps` (no install), extract the two selfie-segmentation .tflite files, check
# their sha256, and install the LiteRT interpreter (`ai-edge-litert`, numpy-2 compatible, the
# `mediapipe` extra in pyproject.toml) to run them.
#
# Usage: bash scripts/setup_mediapipe.sh [MODEL_DIR]    (default ~/.cache/dgslam/models/mediapipe)
# Env:   PYTHON=path/to/python of the venv to install the runtime into (default .venv/bin/python)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
DEST=${1:-$HOME/.cache/dgslam/models/mediapipe}
"$PY" -m pip install -q --disable-pip-version-check "ai-edge-litert==2.3.0" 2>&1 | grep -v "^WARNING: Location" || true
mkdir -p "$DEST"
declare -A SHA=(
  [selfie_segmentation.tflite]=9ee168ec7c8f2a16c56fe8e1cfbc514974cbbb7e434051b455635f1bd1462f5c
  [selfie_segmentation_landscape.tflite]=a77d03f4659b9f6b6c1f5106947bf40e99d7655094b6527f214ea7d451106edd
)
ok=1
for f in "${!SHA[@]}"; do
  [ -f "$DEST/$f" ] && echo "${SHA[$f]}  $DEST/$f" | sha256sum -c --status || ok=0
done
if [ $ok -eq 0 ]; then
  TMP=$(mktemp -d)
  trap 'rm -rf "$TMP"' EXIT
  "$PY" -m pip download -q --disable-pip-version-check --no-deps --only-binary=:all: \
      --python-version 3.11 --platform manylinux_2_28_x86_64 "mediapipe==0.10.21" -d "$TMP" 2>&1 | grep -v "^WARNING: Location" || true
  WHL=$(ls "$TMP"/mediapipe-0.10.21-*.whl)
  "$PY" - "$WHL" "$DEST" <<'PYEOF'
import sys, zipfile, pathlib
whl, dest = sys.argv[1], pathlib.Path(sys.argv[2])
with zipfile.ZipFile(whl) as z:
    for name in ("selfie_segmentation.tflite", "selfie_segmentation_landscape.tflite"):
        data = z.read(f"mediapipe/modules/selfie_segmentation/{name}")
        tmp = dest / (name + ".tmp")
        tmp.write_bytes(data)
        tmp.replace(dest / name)
PYEOF
  for f in "${!SHA[@]}"; do echo "${SHA[$f]}  $DEST/$f" | sha256sum -c; done
fi
"$PY" -c "import ai_edge_litert.interpreter; print('ai-edge-litert ok')"
echo "mediapipe provider ready: models in $DEST"
