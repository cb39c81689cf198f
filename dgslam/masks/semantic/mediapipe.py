"""``provider: mediapipe``: MediaPipe's selfie-segmentation person segmenter, run with LiteRT.

The model (``selfie_segmentation.tflite``, 256 x 256 RGB in [0, 1] -> person probability) is
the one that ships inside the ``mediapipe==0.10.21`` wheel (later releases carry no model).
We do not install mediapipe itself: it pins numpy < 2 and brings opencv-contrib, which clashes
with this project's numpy 2 / opencv-python-headless. Instead ``scripts/setup_mediapipe.sh``
fetches that wheel with ``pip download --no-deps``, extracts the .tflite file, and installs the
``ai-edge-litert`` runtime (Google's TFLite interpreter, numpy-2 compatible), the optional
``mediapipe`` extra of pyproject.toml. Nothing here is needed by the main install.

The image is resized to the model's input (aspect not kept, as MediaPipe's graph does), the
probability map is resized back bilinearly and thresholded.
"""
from __future__ import annotations

import contextlib
import os
import sys
from pathlib import Path
from typing import Optional

import cv2
import numpy as np

from dgslam.masks.semantic.base import SemanticProvider

SETUP_HINT = "run `bash scripts/setup_mediapipe.sh` (installs ai-edge-litert and extracts the model from the mediapipe 0.10.21 wheel)"


def litert_available() -> bool:
    """True when the ``ai_edge_litert`` runtime can be imported."""
    try:
        import ai_edge_litert.interpreter  # noqa: F401
    except Exception:  # noqa: BLE001
        return False
    return True


@contextlib.contextmanager
def _quiet_stderr():
    """File descriptor 2 sent to /dev/null within the block (what native code prints there; Python exceptions still
    propagate). Where the descriptors cannot be duplicated, nothing is changed."""
    try:
        saved = os.dup(2)
        null = os.open(os.devnull, os.O_WRONLY)
    except OSError:
        yield
        return
    try:
        sys.stderr.flush()
        os.dup2(null, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(null)


class MediapipePersonProvider(SemanticProvider):
    """Person masks from the selfie-segmentation model.

    Args:
        model_path: the .tflite file.
        threshold: probability above which a pixel is a person.
        num_threads: interpreter threads.
    """

    name = "mediapipe"

    def __init__(self, model_path: str | Path, threshold: float = 0.5, num_threads: int = 2):
        self.model_path = Path(model_path).expanduser()
        if not self.model_path.is_file():
            raise FileNotFoundError(f"mediapipe model not found: {self.model_path} (masks.semantic.mediapipe_model); {SETUP_HINT}")
        try:
            from ai_edge_litert.interpreter import Interpreter
        except Exception as e:  # noqa: BLE001
            raise ImportError(f"the mediapipe provider needs the ai-edge-litert runtime ({e}); {SETUP_HINT}") from None
        self.threshold = float(threshold)
        with _quiet_stderr():  # LiteRT's C++ side prints an INFO line about its CPU delegate on stderr
            self._it = Interpreter(model_path=str(self.model_path), num_threads=num_threads)
            self._it.allocate_tensors()
        inp = self._it.get_input_details()[0]
        self._in_index = inp["index"]
        self._in_hw = (int(inp["shape"][1]), int(inp["shape"][2]))
        self._out_index = self._it.get_output_details()[0]["index"]

    def probability(self, rgb: np.ndarray) -> np.ndarray:
        """``rgb [H, W, 3]`` (uint8, or float in [0, 1]) -> person probability ``[H, W]`` float32."""
        if rgb.ndim != 3 or rgb.shape[2] != 3:
            raise ValueError(f"mediapipe provider: expected an RGB image [H, W, 3], got {list(rgb.shape)}")
        x = rgb.astype(np.float32)
        if rgb.dtype == np.uint8:
            x = x / 255.0
        h, w = self._in_hw
        x = cv2.resize(x, (w, h), interpolation=cv2.INTER_AREA)
        self._it.set_tensor(self._in_index, np.ascontiguousarray(x[None]))
        self._it.invoke()
        p = self._it.get_tensor(self._out_index)[0, :, :, 0].astype(np.float32)
        return cv2.resize(p, (rgb.shape[1], rgb.shape[0]), interpolation=cv2.INTER_LINEAR)

    def mask(self, name: str, rgb: Optional[np.ndarray] = None, shape: Optional[tuple[int, int]] = None) -> np.ndarray:
        if rgb is None:
            raise ValueError(f"mediapipe provider: frame '{name}' came without its colour image")
        return self.probability(rgb) > self.threshold
