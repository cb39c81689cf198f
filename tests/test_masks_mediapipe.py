"""The optional mediapipe person segmenter (LiteRT runtime + the model from the mediapipe 0.10.21 wheel).

Skipped unless `bash scripts/setup_mediapipe.sh` has been run (runtime importable and model present).
"""
from pathlib import Path

import cv2
import numpy as np
import pytest

from dgslam.masks.config import SemanticConfig
from dgslam.masks.semantic import make_semantic_provider
from dgslam.masks.semantic.mediapipe import litert_available

MODEL = Path(SemanticConfig().mediapipe_model).expanduser()
SHARED = Path(__file__).resolve().parents[2] / "shared"
WALKING = SHARED / "data" / "tum_fr3_walking_xyz_frame" / "rgb_1341846313.553992.png"

pytestmark = pytest.mark.skipif(not (litert_available() and MODEL.is_file()), reason="mediapipe provider not set up (scripts/setup_mediapipe.sh)")


@pytest.mark.skipif(not WALKING.is_file(), reason="shared data absent")
def test_two_people_in_real_walking_frame():
    rgb = cv2.imread(str(WALKING))[:, :, ::-1].copy()
    prov = make_semantic_provider(SemanticConfig(provider="mediapipe"), WALKING.parent)
    m = prov.mask(WALKING.stem, rgb)
    assert m.shape == rgb.shape[:2] and m.dtype == bool
    # hand-drawn boxes around the two people (seated left, standing right) and the empty ceiling
    seated, standing, ceiling = m[200:400, 60:230], m[150:450, 500:630], m[0:90, 250:450]
    assert seated.mean() > 0.5 and standing.mean() > 0.5
    assert ceiling.mean() < 0.05
    assert 0.1 < m.mean() < 0.5


def test_blank_image_has_no_person():
    prov = make_semantic_provider(SemanticConfig(provider="mediapipe"), None)
    rgb = np.full((480, 640, 3), 200, np.uint8)
    assert prov.mask("blank", rgb).mean() < 0.01
    with pytest.raises(ValueError, match="without its colour image"):
        prov.mask("blank", None)
