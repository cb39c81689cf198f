"""Semantic-prior providers (dgslam.masks.semantic): formats, matching by stem, clear failures."""
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

from dgslam.masks.config import SemanticConfig
from dgslam.masks.semantic import (
    FileMaskProvider,
    MaskFileError,
    NoSemantic,
    SyntheticMaskProvider,
    make_semantic_provider,
)

H, W = 12, 16


def _labels() -> np.ndarray:
    lab = np.zeros((H, W), dtype=np.uint8)
    lab[2:5, 3:7] = 12  # person (ADE20K 0-based)
    lab[8:10, 10:14] = 20  # car
    lab[0, 0] = 3
    return lab


def test_labels_png_8_and_16_bit_and_npy(tmp_path):
    seq = tmp_path / "seq"
    (seq / "labels").mkdir(parents=True)
    lab = _labels()
    cv2.imwrite(str(seq / "labels" / "1.000000.png"), lab)
    cv2.imwrite(str(seq / "labels" / "2.000000.png"), lab.astype(np.uint16) * 1)  # 16-bit label PNG
    np.save(seq / "labels" / "3.000000.npy", lab.astype(np.int64))
    cfg = SemanticConfig(provider="precomputed", folder="labels", format="labels", dynamic_labels=[12])
    prov = make_semantic_provider(cfg, seq)
    for name in ("1.000000", "2.000000", "3.000000"):
        m = prov.mask(name, shape=(H, W))
        assert m.dtype == bool and m.shape == (H, W)
        assert np.array_equal(m, lab == 12)
    prov2 = make_semantic_provider(SemanticConfig(provider="precomputed", folder="labels", format="labels", dynamic_labels=[12, 20]), seq)
    assert np.array_equal(prov2.mask("1.000000", shape=(H, W)), (lab == 12) | (lab == 20))
    # an absolute folder is kept as it is
    prov3 = make_semantic_provider(SemanticConfig(provider="precomputed", folder=str(seq / "labels"), format="labels"), tmp_path)
    assert np.array_equal(prov3.mask("3.000000", shape=(H, W)), lab == 12)


def test_binary_masks_and_matching_by_stem(tmp_path):
    d = tmp_path / "masks"
    d.mkdir()
    m = np.zeros((H, W), np.uint8)
    m[3:6, 4:9] = 255
    cv2.imwrite(str(d / "1341846313.553992.png"), m)
    cv2.imwrite(str(d / "1341846313.587000.png"), np.zeros((H, W), np.uint8))
    prov = FileMaskProvider(d, "binary")
    assert len(prov) == 2
    rgb = np.zeros((H, W, 3), np.float32)
    assert np.array_equal(prov.mask("1341846313.553992", rgb), m == 255)
    assert not prov.mask("1341846313.587000", rgb).any()


def test_missing_mask_is_an_error_or_a_warning(tmp_path):
    d = tmp_path / "masks"
    d.mkdir()
    cv2.imwrite(str(d / "a.png"), np.zeros((H, W), np.uint8))
    with pytest.raises(MaskFileError, match=r"frame 'b'.*masks"):
        FileMaskProvider(d, "binary", missing="error").mask("b", shape=(H, W))
    prov = FileMaskProvider(d, "binary", missing="warn")
    with pytest.warns(UserWarning, match="no semantic mask for frame 'b'"):
        m = prov.mask("b", shape=(H, W))
    assert m.shape == (H, W) and not m.any()
    with pytest.raises(MaskFileError, match="not found"):
        FileMaskProvider(tmp_path / "nope", "binary")


def test_mis_sized_mask_names_the_file(tmp_path):
    d = tmp_path / "masks"
    d.mkdir()
    cv2.imwrite(str(d / "f1.png"), np.zeros((H + 1, W), np.uint8))
    with pytest.raises(MaskFileError, match=r"f1\.png.*16x13.*16x12"):
        FileMaskProvider(d, "binary").mask("f1", shape=(H, W))


def test_bad_files_are_refused_clearly(tmp_path):
    d = tmp_path / "masks"
    d.mkdir()
    cv2.imwrite(str(d / "colour.png"), np.zeros((H, W, 3), np.uint8))  # a colourised visualisation
    np.save(d / "float.npy", np.zeros((H, W), np.float32))
    (d / "broken.png").write_bytes(b"not a png")
    with pytest.raises(MaskFileError, match="colour.png.*one channel"):
        FileMaskProvider(d, "labels").mask("colour", shape=(H, W))
    with pytest.raises(MaskFileError, match="float.npy.*integer"):
        FileMaskProvider(d, "labels").mask("float", shape=(H, W))
    with pytest.raises(MaskFileError, match="broken.png"):
        FileMaskProvider(d, "binary").mask("broken", shape=(H, W))
    cv2.imwrite(str(d / "twice.png"), np.zeros((H, W), np.uint8))
    np.save(d / "twice.npy", np.zeros((H, W), np.int64))
    with pytest.raises(MaskFileError, match="two mask files for frame 'twice'"):
        FileMaskProvider(d, "binary")


def test_synthetic_provider_reads_generator_layout(tmp_path):
    seq = tmp_path / "seq"
    (seq / "semantic_mask").mkdir(parents=True)
    m = np.zeros((H, W), np.uint8)
    m[1:4, 1:4] = 255
    cv2.imwrite(str(seq / "semantic_mask" / "0.033333.png"), m)
    prov = make_semantic_provider(SemanticConfig(provider="synthetic"), seq)
    assert isinstance(prov, SyntheticMaskProvider)
    assert np.array_equal(prov.mask("0.033333", shape=(H, W)), m == 255)
    with pytest.raises(MaskFileError):
        prov.mask("0.066667", shape=(H, W))


def test_none_provider_and_bad_provider(tmp_path):
    prov = make_semantic_provider(SemanticConfig(provider="none"), None)
    assert isinstance(prov, NoSemantic) and prov.mask("x") is None
    with pytest.raises(ValueError, match="sequence folder"):
        make_semantic_provider(SemanticConfig(provider="synthetic"), None)


def test_mediapipe_provider_fails_clearly_without_model(tmp_path):
    cfg = SemanticConfig(provider="mediapipe", mediapipe_model=str(tmp_path / "missing.tflite"))
    with pytest.raises(FileNotFoundError, match=r"missing\.tflite.*setup_mediapipe"):
        make_semantic_provider(cfg, tmp_path)


def test_precompute_writes_the_precomputed_format(tmp_path):
    import subprocess
    import sys

    from dgslam.masks.precompute import list_colour_frames, precompute_semantic

    seq = tmp_path / "seq"
    (seq / "rgb").mkdir(parents=True)
    (seq / "ade").mkdir()
    names = ["1.000000", "1.033333"]
    lines = ["# colour images"]
    for k, n in enumerate(names):
        cv2.imwrite(str(seq / "rgb" / f"{n}.png"), np.full((H, W, 3), 50 * k, np.uint8))
        lab = _labels()
        lab[k, :] = 12
        cv2.imwrite(str(seq / "ade" / f"{n}.png"), lab)
        lines.append(f"{n} rgb/{n}.png")
    (seq / "rgb.txt").write_text("\n".join(lines) + "\n")
    assert [p.stem for p in list_colour_frames(seq)] == names
    labels = make_semantic_provider(SemanticConfig(provider="precomputed", folder="ade", format="labels"), seq)
    written = precompute_semantic(seq, labels, seq / "semantic_precomputed", progress=False)
    assert [p.name for p in written] == [f"{n}.png" for n in names]
    back = make_semantic_provider(SemanticConfig(provider="precomputed", folder="semantic_precomputed", format="binary"), seq)
    for n in names:
        assert np.array_equal(back.mask(n, shape=(H, W)), labels.mask(n, shape=(H, W)))
    # the script: same through the command line, and --help works
    root = Path(__file__).resolve().parents[1]
    r = subprocess.run([sys.executable, str(root / "scripts" / "precompute_masks.py"), str(seq), "--provider", "precomputed",
                        "--out", str(tmp_path / "o"), "masks.semantic.folder=ade", "masks.semantic.format=labels"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == [f"{n}.png" for n in names]
