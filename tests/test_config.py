"""Config system: inheritance, overrides, typed errors, base.yaml complete and in sync."""
import dataclasses
import re
import subprocess
import sys
from pathlib import Path

import pytest

from dgslam.config import ConfigError, field_comments, load_typed
from dgslam.slam.config import SLAMConfig, load_slam_config

ROOT = Path(__file__).resolve().parents[1]


def _write(p: Path, text: str) -> Path:
    p.write_text(text)
    return p


def test_inherit_chain_and_override(tmp_path):
    _write(tmp_path / "a.yaml", "tracking:\n  iters: 5\n  w_color: 0.1\n")
    _write(tmp_path / "b.yaml", "inherit_from: a.yaml\ntracking:\n  iters: 7\n")
    cfg = load_slam_config(tmp_path / "b.yaml", ["mapping.iters=3", "render.background=[1,1,1]"])
    assert cfg.tracking.iters == 7  # child wins
    assert cfg.tracking.w_color == 0.1  # parent kept
    assert cfg.mapping.iters == 3
    assert cfg.render.background == [1.0, 1.0, 1.0]


def test_unknown_key_names_key_value_and_file(tmp_path):
    f = _write(tmp_path / "c.yaml", "tracking:\n  itrs: 5\n")
    with pytest.raises(ConfigError) as e:
        load_slam_config(f)
    msg = str(e.value)
    assert "tracking.itrs" in msg and "5" in msg and str(f) in msg


def test_wrong_type_names_key_value_and_file(tmp_path):
    f = _write(tmp_path / "c.yaml", "tracking:\n  iters: many\n")
    with pytest.raises(ConfigError) as e:
        load_slam_config(f)
    msg = str(e.value)
    assert "tracking.iters" in msg and "many" in msg and str(f) in msg and "integer" in msg


def test_override_wrong_type_names_command_line():
    with pytest.raises(ConfigError, match="command line"):
        load_slam_config(None, ["mapping.w_color=abc"])
    with pytest.raises(ConfigError, match="one of"):
        load_slam_config(None, ["render.backend=vulkan"])


def test_missing_files(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_slam_config(tmp_path / "nope.yaml")
    f = _write(tmp_path / "d.yaml", "inherit_from: missing.yaml\n")
    with pytest.raises(ConfigError, match="missing.yaml"):
        load_slam_config(f)


def test_inherit_cycle(tmp_path):
    _write(tmp_path / "x.yaml", "inherit_from: y.yaml\n")
    _write(tmp_path / "y.yaml", "inherit_from: x.yaml\n")
    with pytest.raises(ConfigError, match="cycle"):
        load_slam_config(tmp_path / "x.yaml")


def test_base_yaml_in_sync_with_dataclasses():
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "gen_base_config.py"), "--check"], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    # and it loads to exactly the defaults
    assert load_slam_config(ROOT / "configs" / "base.yaml") == SLAMConfig()


def _all_fields(cls, prefix=""):
    for f in dataclasses.fields(cls):
        yield cls, f, prefix + f.name
        default = cls()
        sub = getattr(default, f.name)
        if dataclasses.is_dataclass(sub):
            yield from _all_fields(type(sub), prefix + f.name + ".")


def test_every_key_documented():
    for cls, f, key in _all_fields(SLAMConfig):
        assert field_comments(cls).get(f.name), f"config key '{key}' ({cls.__name__}) has no comment in its dataclass"


def test_every_key_read_somewhere():
    """Each config field is read as an attribute outside the config definitions (no dead keys)."""
    sources = []
    for p in list((ROOT / "dgslam").rglob("*.py")) + list((ROOT / "scripts").glob("*.py")):
        if p.name in ("config.py", "output_config.py"):
            continue
        sources.append(p.read_text())
    text = "\n".join(sources)
    dead = [key for _, f, key in _all_fields(SLAMConfig) if not re.search(rf"\.{f.name}\b", text)]
    assert not dead, f"config keys never read: {dead}"


def test_exponent_numbers_yaml_leaves_as_strings_are_read_as_numbers():
    from dgslam.slam.config import load_slam_config

    cfg = load_slam_config(None, ["geometry.prior_weight=1e4", "tracking.w_depth=2.5E-1"])
    assert cfg.geometry.prior_weight == 10000.0 and cfg.tracking.w_depth == 0.25
    with pytest.raises(ConfigError, match="geometry.prior_weight"):
        load_slam_config(None, ["geometry.prior_weight=1e4x"])
