"""Run-to-run spread of SLAM variants: the same variant on the same sequence from several start frames and, for the
synthetic presets, several generator seeds; is the difference between two variants larger than that spread?

A run is keyed by ``(variant, sequence, start, seed)`` (``seed`` None for a recorded sequence). ``start`` is the
sequence index of the first frame (``data.start``, after association); a run takes ``frames`` frames from there
(``data.end = start + frames``; ``frames < 0``: to the end). A synthetic preset is generated once, long enough for
the latest start, and every start reads a window of that one sequence. Ground truth is sliced with the frames
(``dgslam.data.sequence.Sequence``), so each run's ATE is over its own window.

Statistics (:func:`summarize`, :func:`beyond_spread`, :func:`paired`) are of plain rows, as the JSON holds them;
ATE in the tables in centimetres, lower is better.
"""
from __future__ import annotations

import itertools
import json
import re
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable, Iterable, Optional

from dgslam.slam.config import load_slam_config
from dgslam.sweep.jobs import VARIANTS, bench_task, fmt, split_sets, synthetic_job, tum_job
from dgslam.sweep.runner import Task, run_tasks
from dgslam.utils.io import write_json_atomic

KEY = ("variant", "sequence", "start", "seed")
# copied from a runner row into a spread row where present (the rpe medians only once the runner reports them)
ROW_FIELDS = ("ate_rmse_m", "fps", "psnr", "rpe_trans_m_median", "rpe_rot_deg_median", "frames", "status", "out",
              "wall_s", "error")
# set by --starts / --seeds / --frames, not by --set
RESERVED = ("data.start", "data.end", "data.synthetic_frames", "data.synthetic_seed", "seed")
_NAME = re.compile(r"^[A-Za-z0-9_.-]+$")


def split_items(text: str) -> list[str]:
    """``"a=1,b=[1, 2],c='x,y'"`` -> ``["a=1", "b=[1, 2]", "c='x,y'"]``: commas outside brackets and quotes."""
    items, cur, depth, quote = [], "", 0, None
    for ch in text:
        if quote:
            quote = None if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch in "[{(":
            depth += 1
        elif ch in "]})":
            depth -= 1
        elif ch == "," and depth == 0:
            items.append(cur.strip())
            cur = ""
            continue
        cur += ch
    items.append(cur.strip())
    return [i for i in items if i]


def parse_variant(text: str) -> tuple[str, list[str]]:
    """``"NAME:key=value,key=value"`` -> ``(NAME, [overrides])``: a variant of ``full`` with extra config overrides."""
    name, sep, rest = text.partition(":")
    name = name.strip()
    if not sep or not _NAME.match(name):
        raise ValueError(f"--variant {text!r}: expected NAME:key=value[,key=value...] (NAME of letters, digits, _ . -)")
    if name in VARIANTS:
        raise ValueError(f"--variant {text!r}: {name} is a built-in variant; choose another name")
    overrides = split_items(rest)
    bad = [o for o in overrides if "=" not in o]
    if not overrides or bad:
        raise ValueError(f"--variant {text!r}: overrides must be key=value, got {bad or 'none'}")
    return name, [*VARIANTS["full"], *overrides]


def parse_ints(text: str, what: str) -> list[int]:
    try:
        out = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"{what}: expected comma-separated integers, got {text!r}") from None
    if not out or any(v < 0 for v in out) or len(set(out)) != len(out):
        raise ValueError(f"{what}: expected distinct integers >= 0, got {text!r}")
    return out


@dataclass(frozen=True)
class SpreadSequence:
    """One sequence of the grid: its label, SLAM config and overrides, whether it is generated (takes seeds), and
    its ``data.stride`` (a run of ``frames`` frames spans ``frames * stride`` sequence indices)."""

    name: str
    config: Path
    overrides: tuple[str, ...]
    synthetic: bool
    stride: int = 1


def sequences(presets: Iterable[str], tum: Iterable[str], camera: Optional[str], starts: list[int], frames: int,
              sets: list[str]) -> list[SpreadSequence]:
    """The grid's sequences (as scripts/bench_slam.py builds them); a preset is generated with ``max(starts) + frames
    * stride`` frames (the preset's count when ``frames < 0``), a TUM folder is read whole and windowed per run."""
    slam_sets, gen_sets = split_sets(sets)
    clash = [s for s in sets if s.split("=", 1)[0].strip() in RESERVED]
    if clash:
        raise ValueError(f"--set {clash}: start, length and seed are set by --starts, --frames and --seeds")
    out = []
    for p in presets:
        name, cfg, ov = synthetic_job(p, -1, slam_sets, gen_sets)
        k = load_slam_config(cfg, ov).data.stride
        if frames > 0:
            name, cfg, ov = synthetic_job(p, max(starts) + frames * k, slam_sets, gen_sets)
        out.append(SpreadSequence(name, cfg, tuple(ov), True, k))
    for t in tum:
        name, cfg, ov = tum_job(t, camera, -1, slam_sets)
        out.append(SpreadSequence(name, cfg, tuple(ov), False, load_slam_config(cfg, ov).data.stride))
    return out


def window(start: int, frames: int, stride: int = 1) -> list[str]:
    """The overrides of ``frames`` frames (every ``stride``-th) from sequence index ``start`` (``frames < 0``: to
    the end); ``data.end`` is a sequence index, one past the last."""
    return [f"data.start={start}", f"data.end={start + frames * stride if frames > 0 else -1}"]


def spread_tasks(seqs: list[SpreadSequence], variants: dict[str, list[str]], starts: list[int], seeds: list[int],
                 frames: int, out_dir: Path, timeout: float, threads: Optional[int] = None) -> list[tuple[tuple, Task]]:
    """``[(key, Task)]`` for every sequence x variant x start (x seed for a synthetic sequence), in that order;
    ``variants``: name -> overrides on top of the sequence's. Run folder ``out_dir/VARIANT/SEQUENCE/startN_seedS``."""
    out = []
    for seq in seqs:
        for (name, v_ov), start in itertools.product(variants.items(), starts):
            for seed in (seeds if seq.synthetic else [None]):
                ov = [*seq.overrides, *window(start, frames, seq.stride)]
                if seed is not None:
                    ov.append(f"data.synthetic_seed={seed}")
                task = bench_task("full", seq.name, seq.config, [*ov, *v_ov], out_dir, timeout, threads=threads)
                sub = f"start{start}" + ("" if seed is None else f"_seed{seed}")
                task = replace(task, variant=name, out=str(Path(out_dir) / name / seq.name.replace("/", "_") / sub))
                out.append(((name, seq.name, start, seed), task))
    return out


def check_configs(tasks: list[tuple[tuple, Task]]) -> None:
    """Load every task's SLAM config (YAML only, nothing run): a bad override fails here, not after hours of runs."""
    for _, t in tasks:
        load_slam_config(t.config, t.overrides)


def spread_row(key: tuple, row: dict) -> dict:
    """The JSON row of one run: its key, then the fields of ``ROW_FIELDS`` the runner row has."""
    out = dict(zip(KEY, key))
    out.update({k: row[k] for k in ROW_FIELDS if k in row})
    out.setdefault("ate_rmse_m", None)
    return out


def load_rows(path: Optional[Path]) -> list[dict]:
    """The rows of an earlier ``--json`` file ([] when there is none)."""
    if path is None or not Path(path).is_file():
        return []
    rows = json.loads(Path(path).read_text())
    if not isinstance(rows, list):
        raise ValueError(f"{path}: expected a JSON list of rows")
    return rows


def row_key(row: dict) -> tuple:
    return tuple(row.get(k) for k in KEY)


def run_spread(tasks: list[tuple[tuple, Task]], json_path: Optional[Path], resume: bool = False,
               runner: Callable = run_tasks, log: Callable[[str], None] = print) -> list[dict]:
    """Run ``tasks`` one after the other; the rows (``resume``: with the done rows of ``json_path``, whose tasks are
    skipped) are written to ``json_path`` after every run, atomically. Returns all rows."""
    rows = [r for r in load_rows(json_path) if r.get("status") == "done"] if resume else []
    done = {row_key(r) for r in rows}
    todo = [(k, t) for k, t in tasks if k not in done]
    if resume:
        log(f"[bench_spread] resume: {len(tasks) - len(todo)} of {len(tasks)} runs already done in {json_path}")
    key_of = {str(Path(t.out)): k for k, t in todo}

    def on_row(row: dict) -> None:
        r = spread_row(key_of[str(Path(row["out"]))], row)
        rows.append(r)
        if r.get("status") != "done":
            log(f"[bench_spread]   FAILED {r['variant']} on {r['sequence']} start {r['start']} seed {r['seed']}: "
                f"{(r.get('error') or '')[-500:]}")
        if json_path:
            write_json_atomic(json_path, rows)

    if json_path:
        write_json_atomic(json_path, rows)
    runner([t for _, t in todo], backend="local", skip_finished=False, on_row=on_row)
    return rows


# ---------------------------------------------------------------------------------------------------- statistics
def summarize(values: Iterable[float]) -> Optional[dict]:
    """``{n, mean, min, max, spread (max - min), rel_spread (spread / mean, None at mean 0)}``; None without values."""
    v = [float(x) for x in values if x is not None]
    if not v:
        return None
    mean = sum(v) / len(v)
    lo, hi = min(v), max(v)
    return {"n": len(v), "mean": mean, "min": lo, "max": hi, "spread": hi - lo,
            "rel_spread": (hi - lo) / mean if mean else None}


def _ok(rows: Iterable[dict], sequence: str, variant: str) -> list[dict]:
    return [r for r in rows if r["sequence"] == sequence and r["variant"] == variant and r.get("status") == "done"]


def group_stats(rows: list[dict]) -> list[dict]:
    """Per (sequence, variant), in the order of first appearance: ``ate_cm``, ``rpe_trans_m_median``,
    ``rpe_rot_deg_median`` summaries (None without values), ``fps_mean`` and ``failed`` (runs not done)."""
    groups = list(dict.fromkeys((r["sequence"], r["variant"]) for r in rows))
    out = []
    for seq, var in groups:
        ok = _ok(rows, seq, var)
        fps = summarize(r.get("fps") for r in ok)
        out.append({
            "sequence": seq, "variant": var,
            "failed": sum(1 for r in rows if r["sequence"] == seq and r["variant"] == var and r.get("status") != "done"),
            "ate_cm": summarize(None if r.get("ate_rmse_m") is None else 100.0 * r["ate_rmse_m"] for r in ok),
            "rpe_trans_m_median": summarize(r.get("rpe_trans_m_median") for r in ok),
            "rpe_rot_deg_median": summarize(r.get("rpe_rot_deg_median") for r in ok),
            "fps_mean": None if fps is None else fps["mean"],
        })  # fmt: skip
    return out


def beyond_spread(a: dict, b: dict) -> bool:
    """Do two summaries differ by more than their spread: ``|mean_a - mean_b| > max(spread_a, spread_b)``?"""
    return abs(a["mean"] - b["mean"]) > max(a["spread"], b["spread"])


def paired(rows: list[dict], sequence: str, a: str, b: str, field: str = "ate_rmse_m") -> dict:
    """Variant ``a`` against ``b`` on ``sequence``, run by run at the same (start, seed): ``n`` pairs, ``mean_diff``
    (mean of ``a - b``, None without pairs), ``a_better`` / ``b_better`` (pairs where it is lower), ``ties``."""
    def by_run(v):
        return {(r["start"], r["seed"]): r[field] for r in _ok(rows, sequence, v) if r.get(field) is not None}

    ra, rb = by_run(a), by_run(b)
    diffs = [ra[k] - rb[k] for k in ra if k in rb]
    return {"n": len(diffs), "mean_diff": sum(diffs) / len(diffs) if diffs else None,
            "a_better": sum(d < 0 for d in diffs), "b_better": sum(d > 0 for d in diffs), "ties": sum(d == 0 for d in diffs)}


def comparisons(rows: list[dict]) -> list[dict]:
    """Every pair of variants on the same sequence (in the order of :func:`group_stats`): ATE (cm) means and spreads,
    whether they differ beyond the spread, and the paired comparison (mean difference in cm)."""
    stats = group_stats(rows)
    out = []
    for sa, sb in itertools.combinations(stats, 2):
        if sa["sequence"] != sb["sequence"] or sa["ate_cm"] is None or sb["ate_cm"] is None:
            continue
        p = paired(rows, sa["sequence"], sa["variant"], sb["variant"])
        if p["mean_diff"] is not None:
            p["mean_diff"] *= 100.0
        out.append({"sequence": sa["sequence"], "a": sa["variant"], "b": sb["variant"],
                    "diff_cm": sa["ate_cm"]["mean"] - sb["ate_cm"]["mean"],
                    "max_spread_cm": max(sa["ate_cm"]["spread"], sb["ate_cm"]["spread"]),
                    "beyond_spread": beyond_spread(sa["ate_cm"], sb["ate_cm"]), "paired": p})
    return out


def _cell(s: Optional[dict], scale: float = 1.0, spec: str = ".2f") -> str:
    return "-" if s is None else f"{s['mean'] * scale:{spec}} ({s['spread'] * scale:{spec}})"


def report(rows: list[dict]) -> str:
    """Two markdown tables: the spread per (sequence, variant), and the variant pairs."""
    head = ("| sequence | variant | n | failed | ATE mean (cm) | min | max | spread | spread / mean | "
            "RPE t median (mm): mean (spread) | RPE r median (deg): mean (spread) | fps mean |")
    lines = [head, "|" + "---|" * 12]
    for g in group_stats(rows):
        a = g["ate_cm"] or {}
        lines.append(
            f"| {g['sequence']} | {g['variant']} | {a.get('n', 0)} | {g['failed']} | {fmt(a.get('mean'), '.2f')} | "
            f"{fmt(a.get('min'), '.2f')} | {fmt(a.get('max'), '.2f')} | {fmt(a.get('spread'), '.2f')} | "
            f"{fmt(a.get('rel_spread'), '.2f')} | {_cell(g['rpe_trans_m_median'], 1000.0)} | "
            f"{_cell(g['rpe_rot_deg_median'], 1.0, '.3f')} | {fmt(g['fps_mean'], '.2f')} |")
    pairs = comparisons(rows)
    if pairs:
        lines += ["", "| sequence | a | b | mean a - b (cm) | max spread (cm) | beyond spread | pairs | "
                  "paired mean a - b (cm) | a better | b better | ties |", "|" + "---|" * 11]
        for c in pairs:
            p = c["paired"]
            lines.append(f"| {c['sequence']} | {c['a']} | {c['b']} | {c['diff_cm']:.2f} | {c['max_spread_cm']:.2f} | "
                         f"{'yes' if c['beyond_spread'] else 'no'} | {p['n']} | {fmt(p['mean_diff'], '.2f')} | "
                         f"{p['a_better']} | {p['b_better']} | {p['ties']} |")
    return "\n".join(lines)
