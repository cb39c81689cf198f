"""A sweep file: sequences x variants, read into :class:`~dgslam.sweep.runner.Task` s, and the results table.

Layout (YAML)::

    base: configs/base.yaml          # optional: the config every run starts from (default: the sequence's own)
    reference: full                  # the variant the ATE ratios are taken against
    frames: 60                       # optional: frames per sequence where a sequence does not say (-1 = all)
    set: [output.mesh=false]         # optional: overrides for every run
    resources: {cpus: 1, memory_gb: 4}   # optional: what each Ray task asks for (default 1 CPU, no memory request)
    timeout_s: 7200                  # optional: seconds per run
    sequences:
      - {preset: walking_xyz, seed: 0, frames: 60}        # a synthetic preset (configs/synthetic_slam/NAME.yaml)
      - {tum: ../shared/data/tum_fr1_rpy_head100, camera: fr1}   # a TUM-layout folder (BONN folders too)
      - {config: configs/scannet/scene0000.yaml, name: scannet0000, overrides: [data.root=/data]}  # any config
      - {config: configs/tum/walking_xyz.yaml, published: {DG-SLAM: 1.6}}   # figures others published (ATE, cm)
    published_note: "DG-SLAM (NeurIPS 2024) Table 1"   # optional: where the published figures come from
    variants:
      full: []                                            # the base config
      no_depth_warp: [configs/ablation/no_depth_warp.yaml] # ablation files ...
      short_map: [mapping.iters=10]                       # ... and/or key=value overrides

A synthetic sequence's ``seed`` is the generator's seed (``data.synthetic_seed``). Paths are taken relative to the
sweep file's folder where such a file exists, else to the project root. Every mistake names the key. A ``tum:``
folder that does not exist, or a ``config:`` sequence whose folder is not under its ``data.root``, is reported as
missing when the sweep runs, and the other sequences run (:func:`missing_sequence`).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np
import yaml

from dgslam.config import ConfigError
from dgslam.data.loader import sequence_path
from dgslam.slam.run import load_run_config
from dgslam.sweep.jobs import TUM_OVERRIDES, fmt, synthetic_job, tum_job
from dgslam.sweep.runner import ROOT, Task

KEYS = {"base", "reference", "frames", "set", "resources", "timeout_s", "sequences", "variants", "published_note"}


@dataclass
class Sequence:
    """One sequence of a sweep: its name (the run folder's), config and overrides."""

    name: str
    config: str
    overrides: list[str] = field(default_factory=list)
    published: dict[str, float] = field(default_factory=dict)  # method -> its published ATE on this sequence (cm)


@dataclass
class Sweep:
    sequences: list[Sequence]
    variants: dict[str, tuple[list[str], list[str]]]  # name -> (ablation files, overrides)
    reference: str
    set: list[str] = field(default_factory=list)
    cpus: float = 1.0
    memory_gb: Optional[float] = None
    timeout_s: float = 7200.0
    path: Optional[Path] = None
    published_note: str = ""

    def tasks(self, out_dir: str | Path, threads: Optional[int] = None) -> list[Task]:
        """Every (sequence, variant), run folder ``OUT/<variant>/<sequence>``; ``threads`` None = ``cpus``."""
        out_dir = Path(out_dir).resolve()
        th = threads if threads is not None else max(1, int(self.cpus))
        return [Task(sequence=s.name, variant=v, config=s.config, overrides=[*s.overrides, *self.set, *ov],
                     ablations=list(ab), out=str(out_dir / v / s.name), timeout_s=self.timeout_s, threads=th)
                for s in self.sequences for v, (ab, ov) in self.variants.items()]


def _resolve(p: str, here: Optional[Path]) -> str:
    cand = Path(p).expanduser()
    if cand.is_absolute():
        return str(cand)
    if here is not None and (here / cand).exists():
        return str((here / cand).resolve())
    return str((ROOT / cand).resolve())


def _err(path, msg: str) -> ConfigError:
    return ConfigError(f"{path or 'sweep'}: {msg}")


def parse_sweep(data: dict, path: Optional[Path] = None) -> Sweep:
    """A sweep from its YAML mapping (``path``: the file, for messages and relative paths)."""
    here = path.parent if path is not None else None
    if not isinstance(data, dict):
        raise _err(path, "a sweep file is a mapping with sequences: and variants:")
    unknown = sorted(set(data) - KEYS)
    if unknown:
        raise _err(path, f"unknown keys {unknown}; known: {sorted(KEYS)}")
    for k in ("sequences", "variants", "reference"):
        if k not in data:
            raise _err(path, f"missing key {k!r}")
    frames = int(data.get("frames", 60))
    base = _resolve(data["base"], here) if data.get("base") else None
    if base is not None and not Path(base).is_file():
        raise _err(path, f"base: no such config {data['base']!r}")
    seqs: list[Sequence] = []
    if not isinstance(data["sequences"], list) or not data["sequences"]:
        raise _err(path, "sequences: a non-empty list")
    for i, s in enumerate(data["sequences"]):
        where = f"sequences[{i}]"
        if not isinstance(s, dict):
            raise _err(path, f"{where}: a mapping such as {{preset: walking_xyz, seed: 0, frames: 60}}")
        n = int(s.get("frames", frames))
        extra = [str(x) for x in s.get("overrides", [])]
        if "preset" in s:
            bad = sorted(set(s) - {"preset", "seed", "frames", "name", "overrides"})
            if bad:
                raise _err(path, f"{where}: unknown keys {bad}")
            seed = int(s.get("seed", 0))
            try:
                name, cfg, ov = synthetic_job(str(s["preset"]), n, [f"data.synthetic_seed={seed}"], [])
            except FileNotFoundError as e:
                raise _err(path, f"{where}: {e}") from None
            name = str(s.get("name", f"{s['preset']}_s{seed}"))
        elif "tum" in s:
            bad = sorted(set(s) - {"tum", "camera", "frames", "name", "overrides"})
            if bad:
                raise _err(path, f"{where}: unknown keys {bad}")
            folder = _resolve(str(s["tum"]), here)
            if not Path(folder).is_dir():  # not here: a 'missing' row when the sweep runs (missing_sequence)
                name, cfg = f"tum/{Path(folder).name}", ROOT / "configs" / "base.yaml"
                ov = [*TUM_OVERRIDES, f"data.sequence={folder}"] + ([f"data.camera='{s['camera']}'"] if s.get("camera") else [])
            else:
                try:
                    name, cfg, ov = tum_job(folder, s.get("camera"), n, [])
                except (FileNotFoundError, ValueError) as e:
                    raise _err(path, f"{where}: {e}") from None
            name = str(s.get("name", name.split("/", 1)[1]))
        elif "config" in s:
            bad = sorted(set(s) - {"config", "frames", "name", "overrides", "published"})
            if bad:
                raise _err(path, f"{where}: unknown keys {bad}")
            cfg = Path(_resolve(str(s["config"]), here))
            if not cfg.is_file():
                raise _err(path, f"{where}: no such config {s['config']!r}")
            ov = [f"data.end={n}"] if n > 0 else []
            name = str(s.get("name", cfg.stem))
        else:
            raise _err(path, f"{where}: needs one of preset:, tum:, config:")
        pub = s.get("published") or {}
        if not isinstance(pub, dict) or not all(isinstance(v, (int, float)) for v in pub.values()):
            raise _err(path, f"{where}: published: a mapping from a method to its ATE in cm")
        seqs.append(Sequence(name=name, config=str(base or cfg), overrides=[*ov, *extra],
                             published={str(k): float(v) for k, v in pub.items()}))
    names = [s.name for s in seqs]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise _err(path, f"sequences: names {dup} appear twice (give each a name:)")
    if not isinstance(data["variants"], dict) or not data["variants"]:
        raise _err(path, "variants: a mapping from a variant name to a list of ablation files and key=value items")
    variants: dict[str, tuple[list[str], list[str]]] = {}
    for v, items in data["variants"].items():
        ab, ov = [], []
        for it in items or []:
            it = str(it)
            if "=" in it:
                ov.append(it)
            elif it.endswith((".yaml", ".yml")):
                f = _resolve(it, here)
                if not Path(f).is_file():
                    raise _err(path, f"variants.{v}: no such ablation file {it!r}")
                ab.append(f)
            else:
                raise _err(path, f"variants.{v}: {it!r} is neither an ablation file (.yaml) nor key=value")
        variants[str(v)] = (ab, ov)
    ref = str(data["reference"])
    if ref not in variants:
        raise _err(path, f"reference: {ref!r} is not one of the variants {list(variants)}")
    res = data.get("resources") or {}
    bad = sorted(set(res) - {"cpus", "memory_gb"})
    if bad:
        raise _err(path, f"resources: unknown keys {bad} (cpus, memory_gb)")
    return Sweep(sequences=seqs, variants=variants, reference=ref, set=[str(x) for x in data.get("set", [])],
                 cpus=float(res.get("cpus", 1)), memory_gb=None if res.get("memory_gb") is None else float(res["memory_gb"]),
                 timeout_s=float(data.get("timeout_s", 7200)), path=path,
                 published_note=str(data.get("published_note", "")))


def load_sweep(path: str | Path) -> Sweep:
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as e:
        raise ConfigError(f"{path}: cannot read the sweep file ({e.strerror})") from None
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML ({e})") from None
    return parse_sweep(data, path.resolve())


def results_table(rows: list[dict], reference: str) -> str:
    """Markdown: one row per run with its ATE as a ratio to the ``reference`` variant's on the same sequence; a
    failed run shows its status and the last line of its error."""
    ref = {r["sequence"]: r.get("ate_rmse_m") for r in rows if r["variant"] == reference}
    lines = [f"| variant | sequence | status | frames | ATE RMSE (cm) | ATE / {reference} | PSNR (dB) | frames/s | "
             "frames lost | error |", "|" + "---|" * 10]
    for r in rows:
        a, f = r.get("ate_rmse_m"), ref.get(r["sequence"])
        ratio = a / f if (a is not None and f) else None
        err = (r.get("error") or "").strip().splitlines()
        lines.append(f"| {r['variant']} | {r['sequence']} | {r.get('status') or '-'} | {fmt(r.get('frames'), 'd')} | "
                     f"{fmt(None if a is None else a * 100, '.2f')} | {fmt(ratio, '.2f')} | {fmt(r.get('psnr'), '.2f')} | "
                     f"{fmt(r.get('fps'), '.2f')} | {fmt(r.get('frames_lost'), 'd')} | "
                     f"{(err[-1][:160] if err else '').replace('|', '/')} |")
    return "\n".join(lines)


def mean_table(rows: list[dict], reference: str) -> str:
    """Markdown: per variant, the mean ATE over the sequences where every variant finished, and its ratio."""
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    seqs = list(dict.fromkeys(r["sequence"] for r in rows))
    ate = {(r["variant"], r["sequence"]): r.get("ate_rmse_m") for r in rows if r.get("status") == "done"}
    common = [s for s in seqs if all(ate.get((v, s)) is not None for v in variants)]
    lines = [f"| variant | mean ATE (cm) over {len(common)} sequences | / {reference} |", "|---|---|---|"]
    ref = np.mean([ate[(reference, s)] for s in common]) if common and reference in variants else None
    for v in variants:
        m = float(np.mean([ate[(v, s)] for s in common])) if common else None
        lines.append(f"| {v} | {fmt(None if m is None else m * 100, '.2f')} | {fmt(None if (m is None or not ref) else m / ref, '.2f')} |")
    return "\n".join(lines)


def missing_sequence(task: Task) -> Optional[str]:
    """Why ``task``'s sequence cannot run here (its folder is not under ``data.root``), or None. Synthetic
    sequences are generated, never missing."""
    cfg = load_run_config(task.config, task.overrides, task.ablations)
    if cfg.data.dataset == "synthetic":
        return None
    folder = Path(sequence_path(cfg.data))
    return None if folder.is_dir() else f"missing: no sequence folder {folder} (data.root={cfg.data.root})"


def published_table(rows: list[dict], sweep: Sweep) -> str:
    """Markdown: per sequence, this run's ATE (the reference variant; SE(3)-aligned, and Sim(3) beside it) next to
    the figures others published for it (the sweep's ``published:``); '' when the sweep has none."""
    methods = list(dict.fromkeys(m for s in sweep.sequences for m in s.published))
    if not methods:
        return ""
    ref = {r["sequence"]: r for r in rows if r["variant"] == sweep.reference}
    head = ["sequence", "ours ATE (cm, SE(3))", "ours ATE (cm, Sim(3))", *[f"{m} (published)" for m in methods]]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for s in sweep.sequences:
        r = ref.get(s.name, {})
        done = r.get("status") == "done"
        a = r.get("ate_rmse_m") if done else None
        a3 = r.get("ate_sim3_rmse_m") if done else None
        ours = fmt(None if a is None else a * 100, ".2f") if done else (r.get("status") or "-")
        lines.append(f"| {s.name} | {ours} | {fmt(None if a3 is None else a3 * 100, '.2f')} | "
                     + " | ".join(fmt(s.published.get(m), ".1f") for m in methods) + " |")
    if sweep.published_note:
        lines.append(f"\nPublished figures: {sweep.published_note}")
    return "\n".join(lines)
