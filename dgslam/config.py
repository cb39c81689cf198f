"""Typed YAML configs with ``inherit_from`` chains and ``key.sub=value`` overrides.

A config file is YAML. ``inherit_from: other.yaml`` (a path relative to the file, or a
list of paths) is loaded first and the file's own keys are merged on top, recursively.
Command-line overrides ``a.b=value`` are applied last; ``value`` is parsed as YAML.

The merged mapping is turned into nested dataclasses (:func:`from_dict`). An unknown key,
a value of the wrong type or a missing file raises :class:`ConfigError`, which names the
key, the value and the file the value came from.

Example::

    cfg = load_config("configs/bonn/balloon.yaml", ["tracking.iters=30"])
    cfg.tracking.iters  # 30
"""
from __future__ import annotations

import dataclasses
import inspect
import os
import re
import tempfile
import types
import typing
from pathlib import Path
from typing import Any, Literal, Union, get_args, get_origin, get_type_hints

import yaml

_FLOAT_EXPONENT = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+")  # 1e4, 2.5E-3: numbers YAML 1.1 leaves as strings

INHERIT_KEY = "inherit_from"
_CMDLINE = "<command line>"


class ConfigError(ValueError):
    """A config problem, with the key, the value and the source file in its message."""


# ----------------------------------------------------------------------------- reading
def _read_yaml(path: Path) -> dict:
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    try:
        with open(path, "r", encoding="utf-8") as f:
            data = yaml.safe_load(f)
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML: {e}") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: the top level must be a mapping, got {type(data).__name__}")
    return data


def _merge(dst: dict, dst_src: dict, src: dict, src_file: str, prefix: str = "") -> None:
    """Merge ``src`` into ``dst`` recursively; ``dst_src`` maps dotted keys to file names."""
    for k, v in src.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and isinstance(dst.get(k), dict):
            _merge(dst[k], dst_src, v, src_file, key + ".")
        else:
            dst[k] = _deepcopy(v)
            _mark(dst_src, key, v, src_file)


def _mark(sources: dict, key: str, v: Any, src_file: str) -> None:
    sources[key] = src_file
    if isinstance(v, dict):
        for k2, v2 in v.items():
            _mark(sources, f"{key}.{k2}", v2, src_file)


def _deepcopy(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _deepcopy(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_deepcopy(x) for x in v]
    return v


def load_yaml_chain(path: str | os.PathLike, _seen: tuple = ()) -> tuple[dict, dict]:
    """Load ``path`` and its ``inherit_from`` parents.

    Returns:
        (merged mapping, {dotted key: file the value came from})
    """
    path = Path(path).resolve()
    if path in _seen:
        chain = " -> ".join(str(p) for p in _seen + (path,))
        raise ConfigError(f"inherit_from cycle: {chain}")
    data = _read_yaml(path)
    merged: dict = {}
    sources: dict = {}
    parents = data.pop(INHERIT_KEY, None)
    if parents is not None:
        if isinstance(parents, str):
            parents = [parents]
        if not isinstance(parents, list) or not all(isinstance(p, str) for p in parents):
            raise ConfigError(f"{path}: key '{INHERIT_KEY}' must be a path or a list of paths, got {parents!r}")
        for p in parents:
            ppath = (path.parent / p)
            if not ppath.is_file():
                raise ConfigError(f"{path}: key '{INHERIT_KEY}' names a missing file: {p} (looked at {ppath})")
            pdata, psrc = load_yaml_chain(ppath, _seen + (path,))
            _merge(merged, sources, pdata, "")
            sources.update(psrc)
    _merge(merged, sources, data, str(path))
    return merged, sources


def parse_override(text: str) -> tuple[list[str], Any]:
    """``"a.b=3"`` -> (["a", "b"], 3). The value is parsed as YAML."""
    if "=" not in text:
        raise ConfigError(f"override {text!r} is not of the form key.sub=value")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key or any(not part for part in key.split(".")):
        raise ConfigError(f"override {text!r}: empty key")
    try:
        value = yaml.safe_load(raw) if raw.strip() != "" else ""
    except yaml.YAMLError:
        value = raw
    return key.split("."), value


def apply_overrides(data: dict, sources: dict, overrides: typing.Iterable[str]) -> None:
    for text in overrides:
        parts, value = parse_override(text)
        node = data
        for p in parts[:-1]:
            nxt = node.get(p)
            if nxt is None:
                nxt = node[p] = {}
            if not isinstance(nxt, dict):
                raise ConfigError(f"override {text!r}: '{p}' is not a section")
            node = nxt
        node[parts[-1]] = value
        _mark(sources, ".".join(parts), value, _CMDLINE)


# ----------------------------------------------------------------------------- typing
def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _convert(tp: Any, value: Any, key: str, sources: dict) -> Any:
    origin = get_origin(tp)
    src = sources.get(key, "<defaults>")

    def bad(expected: str | None = None):
        exp = expected or _type_name(tp)
        return ConfigError(f"key '{key}' = {value!r} (from {src}): expected {exp}")

    if tp is Any:
        return value
    if origin in (Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _convert(a, value, key, sources)
            except ConfigError as e:
                errors.append(str(e))
        raise bad()
    if origin is Literal:
        if value not in get_args(tp):
            raise bad("one of " + ", ".join(repr(a) for a in get_args(tp)))
        return value
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise bad(f"a section (mapping) for {tp.__name__}")
        return from_dict(tp, value, sources, key + ".")
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise bad()
        args = get_args(tp)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(args) != len(value):
                raise bad(f"a list of {len(args)} items")
            return tuple(_convert(a, v, f"{key}[{i}]", {f"{key}[{i}]": src}) for i, (a, v) in enumerate(zip(args, value)))
        inner = args[0] if args else Any
        out = [_convert(inner, v, f"{key}[{i}]", {f"{key}[{i}]": src}) for i, v in enumerate(value)]
        return tuple(out) if origin is tuple else out
    if origin is dict:
        if not isinstance(value, dict):
            raise bad()
        return dict(value)
    if tp is bool:
        if not isinstance(value, bool):
            raise bad("true or false")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad("an integer")
        return value
    if tp is float:
        if isinstance(value, str) and _FLOAT_EXPONENT.fullmatch(value.strip()):
            value = float(value)  # YAML 1.1 reads 1e4 (no dot, no exponent sign) as a string
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad("a number")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise bad("a string")
        return value
    if isinstance(tp, type) and isinstance(value, tp):
        return value
    raise bad()


def from_dict(cls: type, data: dict, sources: dict | None = None, prefix: str = ""):
    """Build dataclass ``cls`` from a mapping; missing keys take the dataclass defaults.

    Raises:
        ConfigError: on an unknown key or a value of the wrong type.
    """
    sources = sources or {}
    hints = get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    kwargs = {}
    for k, v in data.items():
        key = f"{prefix}{k}"
        if k not in names:
            src = sources.get(key, "<unknown>")
            section = prefix[:-1] or "the top level"
            known = ", ".join(sorted(names))
            raise ConfigError(f"unknown key '{key}' = {v!r} (from {src}); {section} knows: {known}")
        kwargs[k] = _convert(hints[k], v, key, sources)
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"section '{prefix[:-1] or cls.__name__}': {e}") from None


def to_dict(obj: Any) -> Any:
    """Dataclass (nested) -> plain dict / list / scalars, fit for YAML."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj


def load_typed(cls: type, path: str | os.PathLike | None, overrides: typing.Iterable[str] = ()):
    """Load a YAML chain (or nothing) plus overrides into dataclass ``cls``."""
    if path is None:
        data, sources = {}, {}
    else:
        data, sources = load_yaml_chain(path)
    apply_overrides(data, sources, list(overrides))
    return from_dict(cls, data, sources)


def write_yaml_atomic(obj: Any, path: str | os.PathLike) -> None:
    """Write ``to_dict(obj)`` as YAML to ``path`` atomically (temp file + rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            yaml.safe_dump(to_dict(obj), f, sort_keys=False)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


# ----------------------------------------------------------------------------- documentation
def field_comments(cls: type) -> dict[str, str]:
    """``{field: comment}`` from the ``# ...`` trailing each field line of dataclass ``cls``'s source."""
    src = inspect.getsource(cls)
    out = {}
    pat = re.compile(r"^\s+(\w+)\s*:\s*[^#]*?#\s*(?:type:\s*ignore\S*\s*#\s*)?(.*)$")
    for line in src.splitlines():
        m = pat.match(line)
        if m:
            out[m.group(1)] = m.group(2).strip()
    return out


def documented_yaml(cls: type, indent: int = 0) -> str:
    """YAML text of ``cls``'s defaults, every key followed by its comment (used for configs/base.yaml)."""
    lines = []
    pad = "  " * indent
    comments = field_comments(cls)
    obj = cls()
    for f in dataclasses.fields(cls):
        value = getattr(obj, f.name)
        doc = comments.get(f.name, "")
        if dataclasses.is_dataclass(value):
            head = f"{pad}{f.name}:"
            lines.append(f"{head}  # {doc}" if doc else head)
            lines.append(documented_yaml(type(value), indent + 1))
        else:
            text = yaml.safe_dump({f.name: to_dict(value)}, default_flow_style=True, width=10_000).strip()
            text = text[1:-1] if text.startswith("{") else text  # flow mapping braces off
            lines.append(f"{pad}{text}" + (f"  # {doc}" if doc else ""))
    return "\n".join(lines)
