#!/usr/bin/env python
"""Prove that a refactor changes no result: the same runs on REF_COMMIT and on this working tree, compared bit for bit.

Usage::

    python scripts/check_same.py REF_COMMIT [--quick] [--cases a,b,...] [--cache DIR] [--rerun-ref] [--keep]
                                 [--json FILE] [--set KEY=VALUE ...]

    python scripts/check_same.py HEAD --quick                  # the development loop: short clips, a few minutes
    python scripts/check_same.py 76fa988                       # the full set
    python scripts/check_same.py 76fa988 --cases crowd,resume --json same.json

Time on the project's 2-core machine while other jobs kept it loaded (load average 5-10; 21 Dec 2026): ``--quick``
5 min with the reference to run, 2.2 min with it cached; the full set 42 min with the reference to run, 7 min of it
generating the two 150-frame synthetic sequences (once: they stay in CACHE/data), and about 18 min with it cached
(the working tree's runs only). fr1_rpy is the longest case (5-7 min a tree).

The working tree is the checkout holding this script, uncommitted changes included. The reference tree is
``git archive REF_COMMIT`` unpacked into a temporary folder (removed at the end unless ``--keep``): unlike ``git
worktree add`` it registers nothing in the repository, which other checkouts share, and leaves nothing to prune when
the check is killed. The working tree's built CPU kernel (``dgslam/render/_rasterize_cpu*.so``) is copied into it;
``dgslam.render.cpu_kernel`` uses it only where it was built from the reference's kernel source (its SHA-256 must
match) and compiles the reference's kernel just in time otherwise, so each tree runs its own kernel source. Every run
is ``sys.executable <tree>/scripts/run_slam.py CONFIG key=value ... --out DIR --no-progress`` with
``PYTHONPATH=<tree>`` and the tree as working folder (each tree is checked to import its own ``dgslam``).

Same input: the synthetic sequences are generated once, by the working tree's data layer (``data.cache_dir`` =
``CACHE/data``), and both trees read that folder as a TUM-layout sequence (``data.dataset=tum data.root=/
data.sequence=FOLDER``, as tests/tiny_runs.py). That is the same code path as ``data.dataset=synthetic`` (which
generates into its cache and then reads the folder with the same TUM loader), but the reference never generates:
a generator changed between the trees, or a different cache key, cannot give the two trees different frames. Each
input folder's content hash (every file's bytes) is part of the cached reference's key.

Cases (``--cases``, comma-separated; default all):

* ``walking_xyz``: synthetic walking_xyz, 150 frames, ``configs/synthetic_slam/walking_xyz.yaml`` as it is (pipelined);
* ``sequential``: the same with ``slam.pipelined=false``;
* ``crowd``: synthetic crowd, 150 frames, ``configs/synthetic_slam/crowd.yaml`` (pipelined);
* ``fr1_rpy``: real TUM fr1/rpy frames 400-599 (``../shared/data/tum_fr1_rpy_400_599``, 181 associated frames),
  ``configs/tum/tum.yaml`` with ``data.camera=fr1 masks.semantic.provider=none`` (no person in the scene) and the
  CPU resolution written out (``data.resize=[320, 240]``, map and fine tracking at 160 x 120, as scripts/bench_slam.py);
* ``faults``: synthetic walking_halfsphere_fast (the camera at real hand-held speeds), 90 frames, its config with a
  1-second blackout (``data.faults=[blackout:30-59]``: empty colour and depth while the camera moves on): the run
  loses those frames and relocalises after them (checked: ``frames_lost`` >= 1 and ``relocalisations`` >= 1 in both
  trees' metrics, else the case fails, as it would not be testing recovery; walking_xyz's slow camera is tracked
  straight through a blackout, with no relocalisation);
* ``resume``: ``walking_xyz`` killed and resumed twice on the working tree (``python -m dgslam.cli.resume_check
  --kill-at-commit N --stage torn``, then ``--resume`` killed inside its N-th commit at ``--stage uncollected``, then
  ``--resume`` to the end), compared with the reference's uninterrupted ``walking_xyz`` and with the working tree's.

The cases on ``../shared`` are skipped with one line where that folder is not there. ``--quick`` runs the same cases
on short clips with tests/tiny_runs.py's small settings (synthetic 40 frames at 160 x 120; fr1/rpy the first 40
frames at 160 x 120; the blackout on 90 frames at 160 x 120). ``--set KEY=VALUE`` adds an override to every run (part
of the cache key), e.g. ``--set device=cpu`` on a machine with a GPU.

Reference outputs are cached in ``CACHE/<full REF sha>/[quick/]<run>/`` (default CACHE: ``output/check_same`` of the
working tree) with a ``<run>.json`` key (config, overrides, input hash, python, torch, CPU, kernel build): a second
check against the same REF runs only the working tree (``--rerun-ref`` runs the reference again). The working
tree's outputs of the last check are in ``CACHE/work/[quick/]<run>/``.

Compared per case: ``traj_est.txt`` and ``map.ply`` byte for byte (when they differ: the first differing line and
the largest pose difference; the first differing byte and vertex), and every leaf of ``metrics.json`` exactly
(numbers, flags, strings; a key only one side has is a difference) except those in ``IGNORED_METRICS`` (timing,
speed, memory, host paths), in pipelined runs ``PIPELINED_IGNORED`` (the trace's Gaussian counts, a snapshot of the
worker thread's progress), and for ``resume`` ``RESUME_IGNORED``. Output: a table (case | traj | map |
metrics | ATE ref | ATE new | seconds ref / new), the differences under it; ``--json FILE`` writes it as JSON.
Exit code 0 only when every case that ran is identical, 1 otherwise, 2 for a usage error (one line).
"""
from __future__ import annotations

import argparse
import dataclasses
import fnmatch
import hashlib
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Optional, Union

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
RUN_TIMEOUT_S = 3600.0  # seconds for one run; the longest (fr1_rpy) took 7 min on the loaded 2-core machine

# metrics.json leaves not compared (dotted paths, ``*`` = any key or list index) and why
IGNORED_METRICS = {
    "wall_s": "seconds since the run started: the host's speed",
    "run_wall_s": "the same, at the end of the loop",
    "fps": "frames per second of the loop: speed",
    "loop_s": "seconds of the loop: speed",
    "setup_s": "seconds of the one-time costs: speed",
    "setup.*_s": "seconds of each one-time cost (sequence_s, models_s, kernel_s): speed",
    "timing_s": "seconds per stage (frontend, masks, tracking, mapping, finish, mapping_wait): speed",
    "mesh_s": "seconds of the mesh fusion: speed",
    "peak_mb": "peak resident memory (MiB): allocator and host",
    "peak_gpu_mb": "the GPU's peak memory (MiB): allocator and host",
    "trace.*.1": "a trace point's loop seconds ([frames, loop_s, rss_mb, gaussians, keyframes]): speed",
    "trace.*.2": "a trace point's resident MiB: allocator and host",
    "sequence": "path of the input folder: where the data lies, not a result",
}
# ... and in a pipelined run (the default), where the mapping worker thread runs beside the loop
PIPELINED_IGNORED = {
    "trace.*.3": "a trace point's Gaussian count: the map size after the last mapping task the worker thread had "
                 "finished when the loop wrote the point, which depends on scheduling (compared in sequential runs)",
}
# keys the working tree no longer writes on purpose: (the value the reference always had there, why); such a key passes
# only when it is missing on the working side and the reference holds exactly that value
REMOVED_METRICS = {
    "mapping.skipped": (0, "keyframes skipped by mapping.skip_novelty, removed in issue 29 (at its default, 0, it "
                           "never skipped one: the count was always 0)"),
}
# keys the working tree writes and the reference did not (new figures, not a changed result); such a key passes only
# when it is missing on the reference side
ADDED_METRICS = {
    "rpe_trans_m_median": "median consecutive-frame translation error, added in issue 31",
    "rpe_rot_deg_median": "median consecutive-frame rotation error, added in issue 31",
    "readout_ms": "the rolling-shutter readout the run used (data.readout_ms resolved), added in issue 31",
}
RESUME_IGNORED = {
    "resumes": "how many times the run was resumed (an uninterrupted run has no such key)",
    "resumed_at_frame": "where the last resume started (likewise)",
}


# ---------------------------------------------------------------------------------------------------- comparisons
def _data_lines(path: Path) -> list[str]:
    return [ln for ln in path.read_text().splitlines() if ln.strip() and not ln.startswith("#")]


def compare_trajectories(a: Path, b: Path) -> dict:
    """Two TUM trajectory files (``timestamp tx ty tz qx qy qz qw``): ``same`` (bytes), and where they differ the
    first differing line (1-based, of the file), both lines, the pose counts, and the largest absolute difference of
    the translations (m) and of the quaternions over the poses both have (paired in order)."""
    ra, rb = a.read_bytes(), b.read_bytes()
    if ra == rb:
        return {"same": True}
    la, lb = ra.decode().splitlines(), rb.decode().splitlines()
    first = next((i for i, (x, y) in enumerate(zip(la, lb)) if x != y), min(len(la), len(lb)))
    pa = [[float(v) for v in ln.split()] for ln in _data_lines(a)]
    pb = [[float(v) for v in ln.split()] for ln in _data_lines(b)]
    pairs = list(zip(pa, pb))
    out = {"same": False, "first_line": first + 1, "line_a": la[first] if first < len(la) else None,
           "line_b": lb[first] if first < len(lb) else None, "poses": [len(pa), len(pb)],
           "max_dt": max((abs(x[0] - y[0]) for x, y in pairs), default=0.0),
           "max_dtrans_m": max((abs(u - v) for x, y in pairs for u, v in zip(x[1:4], y[1:4])), default=0.0),
           "max_dquat": max((abs(u - v) for x, y in pairs for u, v in zip(x[4:8], y[4:8])), default=0.0)}
    return out


def _ply_layout(data: bytes) -> tuple[bytes, int, list[tuple[str, str]], int]:
    """(header, vertex count, [(property, numpy type)], byte offset of the body) of a binary little-endian PLY with
    one ``vertex`` element (what dgslam/gaussians/ply.py writes)."""
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end]
    types = {"float": "<f4", "float32": "<f4", "double": "<f8", "uchar": "u1", "uint8": "u1", "int": "<i4",
             "int32": "<i4", "uint": "<u4", "short": "<i2", "ushort": "<u2"}
    count, props = 0, []
    for ln in header.decode("ascii", "replace").splitlines():
        w = ln.split()
        if w[:2] == ["element", "vertex"]:
            count = int(w[2])
        elif w[:1] == ["property"] and len(w) == 3:
            props.append((w[2], types.get(w[1], "<f4")))
    return header, count, props, end


def compare_ply(a: Path, b: Path) -> dict:
    """Two PLY files: ``same`` (bytes), and where they differ the first differing byte, the sizes and vertex counts,
    and when the headers match the vertices whose bytes differ (how many, the first one and its first differing
    property) and the largest absolute difference of any property over them (``inf`` where a NaN meets a number)."""
    import numpy as np

    ra, rb = a.read_bytes(), b.read_bytes()
    if ra == rb:
        return {"same": True}
    first = next((i for i, (x, y) in enumerate(zip(ra, rb)) if x != y), min(len(ra), len(rb)))
    out: dict = {"same": False, "first_byte": first, "sizes": [len(ra), len(rb)]}
    try:
        ha, na, props, off_a = _ply_layout(ra)
        hb, nb, _, off_b = _ply_layout(rb)
    except (ValueError, IndexError) as e:
        out["error"] = f"first differing byte {first}; not a PLY this script reads: {e}"
        return out
    out["vertices"] = [na, nb]
    if ha != hb:
        out["header_differs"] = True
        return out
    dt = np.dtype(props)
    n = min(na, nb, (len(ra) - off_a) // dt.itemsize, (len(rb) - off_b) // dt.itemsize)
    raw_a = np.frombuffer(ra, np.uint8, count=n * dt.itemsize, offset=off_a).reshape(n, dt.itemsize)
    raw_b = np.frombuffer(rb, np.uint8, count=n * dt.itemsize, offset=off_b).reshape(n, dt.itemsize)
    rows = (raw_a != raw_b).any(axis=1)
    out["vertices_differing"] = int(rows.sum())
    if rows.any():
        i = int(np.argmax(rows))
        col = int(np.argmax(raw_a[i] != raw_b[i]))
        out["first_vertex"] = i
        out["first_property"] = next(n for n, (t, off) in dt.fields.items() if off <= col < off + t.itemsize)
        va, vb = raw_a[rows].copy().view(dt).ravel(), raw_b[rows].copy().view(dt).ravel()
        worst = [np.nan_to_num(np.abs(va[p].astype(np.float64) - vb[p].astype(np.float64)), nan=np.inf).max()
                 for p in dt.names]
        out["max_abs"] = float(max(worst))
    return out


def flatten(tree, prefix: tuple = ()) -> dict[tuple, object]:
    """Nested dicts and lists -> ``{path: leaf}`` (path items: keys and list indices)."""
    if isinstance(tree, dict):
        items = tree.items()
    elif isinstance(tree, list):
        items = enumerate(tree)
    else:
        return {prefix: tree}
    out: dict[tuple, object] = {}
    for k, v in items:
        out.update(flatten(v, prefix + (k,)))
    if not out:  # an empty dict or list is a leaf of its own
        out[prefix] = tree
    return out


def ignored(path: tuple, patterns) -> bool:
    """``path`` (from :func:`flatten`) is one of ``patterns`` (dotted, ``*`` = any item) or lies under one."""
    parts = [str(p) for p in path]
    for pat in patterns:
        pp = pat.split(".")
        if len(pp) <= len(parts) and all(fnmatch.fnmatchcase(x, p) for x, p in zip(parts, pp)):
            return True
    return False


def _same_leaf(x, y) -> bool:
    """Exact: the same type class (a flag is not a number, 1 is not 1.0) and value; NaN equals NaN."""
    if type(x) is not type(y):
        return False
    if isinstance(x, float) and math.isnan(x) and math.isnan(y):
        return True
    return x == y


def compare_metrics(a: dict, b: dict, ignore=IGNORED_METRICS) -> dict:
    """Every leaf of two ``metrics.json`` dicts except the ``ignore`` patterns: ``same`` and ``differences``
    (``[dotted path, a's value, b's value]``; a missing leaf is ``"<missing>"``)."""
    fa, fb = flatten(a), flatten(b)
    diffs = []
    for p in sorted(set(fa) | set(fb), key=lambda p: [str(x) for x in p]):
        if ignored(p, ignore):
            continue
        x, y = fa.get(p, "<missing>"), fb.get(p, "<missing>")
        removed = REMOVED_METRICS.get(".".join(str(q) for q in p))
        if removed is not None and y == "<missing>" and _same_leaf(x, removed[0]):
            continue
        if x == "<missing>" and ".".join(str(q) for q in p) in ADDED_METRICS:
            continue
        if not _same_leaf(x, y):
            diffs.append([".".join(str(s) for s in p), x, y])
    return {"same": not diffs, "differences": diffs}


def compare_runs(ref: Path, new: Path, ignore=IGNORED_METRICS) -> dict:
    """``{traj, map, metrics}`` comparisons of two finished run folders (a missing file: ``same`` false, ``error``)."""
    out = {}
    for key, name, fn in (("traj", "traj_est.txt", compare_trajectories), ("map", "map.ply", compare_ply),
                          ("metrics", "metrics.json", None)):
        a, b = ref / name, new / name
        missing = [str(p) for p in (a, b) if not p.is_file()]
        if missing:
            out[key] = {"same": False, "error": f"missing {', '.join(missing)}"}
        elif fn is None:
            out[key] = compare_metrics(json.loads(a.read_text()), json.loads(b.read_text()), ignore)
        else:
            out[key] = fn(a, b)
    return out


def describe(kind: str, c: dict) -> str:
    """One line saying how a comparison ``c`` of ``kind`` (traj | map | metrics) differs."""
    if c.get("error"):
        return c["error"]
    if kind == "traj":
        return (f"first difference at line {c['first_line']}: {c['line_a']!r} vs {c['line_b']!r}; poses "
                f"{c['poses'][0]} / {c['poses'][1]}; max |d| translation {c['max_dtrans_m']:.3g} m, quaternion "
                f"{c['max_dquat']:.3g}, time stamp {c['max_dt']:.3g} s")
    if kind == "map":
        s = f"first differing byte {c['first_byte']}; sizes {c['sizes'][0]} / {c['sizes'][1]} bytes"
        if "vertices" in c:
            s += f"; vertices {c['vertices'][0]} / {c['vertices'][1]}"
        if c.get("header_differs"):
            s += "; the headers differ"
        elif c.get("vertices_differing"):
            s += (f"; {c['vertices_differing']} vertices differ, the first {c['first_vertex']} "
                  f"({c['first_property']}); max |d| {c['max_abs']:.3g}")
        return s
    d = c["differences"]
    shown = "; ".join(f"{p}: {x!r} -> {y!r}" for p, x, y in d[:8])
    hint = all(p.split(".")[-1].endswith(("_s", "_ms", "_mb", "fps")) for p, _, _ in d)  # only timing-like keys
    return (f"{len(d)} leaves differ: {shown}" + (" ..." if len(d) > 8 else "") +
            (" (a timing/memory key not in IGNORED_METRICS? add it there with its reason)" if hint else ""))


# ---------------------------------------------------------------------------------------------------- cases
@dataclass(frozen=True)
class Synthetic:
    """A sequence the working tree's generator makes: ``config``'s preset, ``frames`` frames, ``generator``
    overrides (``data.synthetic_overrides``)."""

    config: str
    frames: int
    generator: tuple[str, ...] = ()


@dataclass(frozen=True)
class Folder:
    """A TUM-layout folder that is there already (real frames)."""

    path: Path


@dataclass(frozen=True)
class RunSpec:
    """One run: ``config`` (relative to the tree) with ``overrides`` on ``data`` (its folder added as TUM)."""

    name: str
    config: str
    overrides: tuple[str, ...]
    data: Union[Synthetic, Folder]


@dataclass(frozen=True)
class Case:
    """A row of the table: ``run`` on both trees (``kind`` run | faults), or (``resume``) ``run`` killed and resumed
    on the working tree, compared with both trees' uninterrupted ``run``; ``kill_at``: the commit each kill is in."""

    name: str
    run: RunSpec
    kind: str = "run"
    kill_at: int = 0


TINY = ("mapping.iters=6", "mapping.min_iters=2", "mapping.first_iters=20", "output.save_every=4", "output.mesh=false")
TINY_SYNTH = ("data.resize=null", *TINY, "frontend.filter_thresh=4.0")  # tests/tiny_runs.py: 160 x 120 frames
SMALL_GEN = ("sensor.width=160", "sensor.height=120")
REAL = ("data.camera=fr1", "masks.semantic.provider=none")  # fr1/rpy: a static office, no person prior needed
REAL_CPU = ("data.resize=[320, 240]", "mapping.downscale=2", "tracking.downscale=2")  # scripts/bench_slam.py's
REAL_TINY = ("data.resize=[160, 120]", "mapping.downscale=1", "tracking.downscale=1", *TINY)  # tests/test_resume.py
BLACKOUT = "data.faults=[blackout:30-59]"  # 1 s of empty colour and depth while the camera moves on


def cases(quick: bool, shared: Path = SHARED) -> list[Case]:
    """The full set, or (``quick``) the same on short, small clips; see the module docstring."""
    walk, crowd = "configs/synthetic_slam/walking_xyz.yaml", "configs/synthetic_slam/crowd.yaml"
    fast, tum = "configs/synthetic_slam/walking_halfsphere_fast.yaml", "configs/tum/tum.yaml"
    rpy = Folder(shared / "tum_fr1_rpy_400_599")
    if quick:
        w = RunSpec("walking_xyz", walk, TINY_SYNTH, Synthetic(walk, 40, SMALL_GEN))
        return [Case("walking_xyz", w),
                Case("sequential", dataclasses.replace(w, name="sequential",
                                                       overrides=(*w.overrides, "slam.pipelined=false"))),
                Case("crowd", RunSpec("crowd", crowd, TINY_SYNTH, Synthetic(crowd, 40, SMALL_GEN))),
                Case("fr1_rpy", RunSpec("fr1_rpy", tum, (*REAL, *REAL_TINY, "data.end=40"), rpy)),
                Case("faults", RunSpec("faults", fast, (*TINY_SYNTH, BLACKOUT), Synthetic(fast, 90, SMALL_GEN)),
                     kind="faults"),
                Case("resume", w, kind="resume", kill_at=2)]
    w = RunSpec("walking_xyz", walk, (), Synthetic(walk, 150))
    return [Case("walking_xyz", w),
            Case("sequential", dataclasses.replace(w, name="sequential", overrides=("slam.pipelined=false",))),
            Case("crowd", RunSpec("crowd", crowd, (), Synthetic(crowd, 150))),
            Case("fr1_rpy", RunSpec("fr1_rpy", tum, (*REAL, *REAL_CPU), rpy)),
            Case("faults", RunSpec("faults", fast, (BLACKOUT,), Synthetic(fast, 90)), kind="faults"),
            Case("resume", w, kind="resume", kill_at=5)]


# ---------------------------------------------------------------------------------------------------- input data
_GENERATE = """
import sys
from dgslam.data import load_sequence
from dgslam.slam.run import load_run_config
config, frames, cache, *gen = sys.argv[1:]
ov = [f"data.synthetic_frames={frames}", f"data.cache_dir={cache}"]
if gen:
    ov.append("data.synthetic_overrides=[" + ", ".join(gen) + "]")
print(load_sequence(load_run_config(config, ov).data).path)
"""


def tree_env(tree: Path) -> dict:
    """The environment of a process of ``tree``: this one's, with ``PYTHONPATH=<tree>`` only."""
    return {**os.environ, "PYTHONPATH": str(tree)}


def generate(spec: Synthetic, cache: Path) -> Path:
    """The folder of ``spec`` generated by the working tree's data layer into ``cache/data`` (reused when there)."""
    p = subprocess.run([sys.executable, "-c", _GENERATE, spec.config, str(spec.frames), str(cache / "data"),
                        *spec.generator], cwd=ROOT, env=tree_env(ROOT), capture_output=True, text=True)
    if p.returncode != 0:
        raise RuntimeError(f"generating {spec.config} ({spec.frames} frames) failed: {_last_line(p.stderr)}")
    return Path(p.stdout.strip().splitlines()[-1])


def fingerprint(folder: Path) -> str:
    """SHA-256 over every file of ``folder`` (relative path and bytes, in sorted order)."""
    h = hashlib.sha256()
    for f in sorted(p for p in folder.rglob("*") if p.is_file()):
        h.update(str(f.relative_to(folder)).encode() + b"\0")
        with open(f, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


def data_overrides(folder: Path) -> tuple[str, ...]:
    """Read ``folder`` as a TUM-layout sequence (tests/tiny_runs.py ``tum_overrides``)."""
    return ("data.dataset=tum", "data.root=/", f"data.sequence={folder}")


# ---------------------------------------------------------------------------------------------------- trees, runs
def _last_line(text: str) -> str:
    lines = [ln for ln in (text or "").splitlines() if ln.strip()]
    return lines[-1] if lines else "(no output)"


def resolve_ref(ref: str) -> str:
    """The full sha of commit ``ref`` in the working tree's repository; ``ValueError`` (one line) otherwise."""
    p = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--verify", "--quiet", f"{ref}^{{commit}}"],
                       capture_output=True, text=True)
    if p.returncode != 0 or not p.stdout.strip():
        raise ValueError(f"REF_COMMIT {ref!r} is not a commit of the repository at {ROOT} "
                         f"(git rev-parse: {_last_line(p.stderr) if p.stderr.strip() else 'unknown revision'})")
    return p.stdout.strip()


def make_ref_tree(sha: str) -> Path:
    """``git archive sha`` unpacked into a new temporary folder, with the working tree's CPU kernel build."""
    tree = Path(tempfile.mkdtemp(prefix=f"check_same_{sha[:8]}_"))
    archive = subprocess.Popen(["git", "-C", str(ROOT), "archive", "--format=tar", sha], stdout=subprocess.PIPE)
    untar = subprocess.run(["tar", "-x", "-C", str(tree)], stdin=archive.stdout, capture_output=True, text=True)
    archive.stdout.close()
    if archive.wait() != 0 or untar.returncode != 0:
        shutil.rmtree(tree, ignore_errors=True)
        raise RuntimeError(f"git archive {sha[:12]} | tar -x failed: {_last_line(untar.stderr)}")
    for so in kernel_builds(ROOT):
        shutil.copy2(so, tree / "dgslam" / "render" / so.name)
    return tree


def kernel_builds(tree: Path) -> list[Path]:
    """The install-time CPU kernel builds of ``tree`` (dgslam/render/cpu_kernel.py's ``installed``)."""
    return sorted((tree / "dgslam" / "render").glob("_rasterize_cpu*.so"))


def check_imports_own(tree: Path) -> None:
    """Raise unless a process with ``tree``'s environment imports ``tree``'s dgslam (not an installed one)."""
    p = subprocess.run([sys.executable, "-c", "import dgslam; print(dgslam.__file__)"], cwd=tree, env=tree_env(tree),
                       capture_output=True, text=True)
    got = Path(p.stdout.strip()).resolve() if p.returncode == 0 else None
    if got is None or tree.resolve() not in got.parents:
        raise RuntimeError(f"PYTHONPATH={tree} imports dgslam from {got or _last_line(p.stderr)}, not from that tree")


def host_key() -> dict:
    """What a cached reference run depends on besides the code and the input: interpreter, torch, CPU, kernel."""
    cpu = ""
    try:
        cpu = next((ln.split(":", 1)[1].strip() for ln in Path("/proc/cpuinfo").read_text().splitlines()
                    if ln.startswith("model name")), "")
    except OSError:
        pass
    try:
        torch = metadata.version("torch")
    except metadata.PackageNotFoundError:
        torch = None
    kernels = {so.name: hashlib.sha256(so.read_bytes()).hexdigest() for so in kernel_builds(ROOT)}
    return {"python": sys.executable, "python_version": platform.python_version(), "torch": torch,
            "machine": platform.machine(), "cpu": cpu, "nproc": os.cpu_count(), "kernel_builds": kernels}


@dataclass
class RunResult:
    """A finished (or failed) run folder: ``rc`` 0 when it finished, ``seconds`` of wall time, ``cached``."""

    out: Path
    rc: int
    seconds: float
    cached: bool = False
    error: str = ""
    metrics: dict = field(default_factory=dict)


def run_command(tree: Path, config: str, overrides: tuple[str, ...], out: Path, resume: bool = False,
                kill: Optional[tuple[int, str]] = None) -> list[str]:
    """``tree``'s ``run_slam.py`` command line (``kill`` = (commit, stage): through the tree's resume_check module,
    ``dgslam.cli.resume_check``, or ``dgslam.eval.resume_check`` in trees before it moved)."""
    args = [config, *overrides, "--out", str(out), "--no-progress"] + (["--resume"] if resume else [])
    if kill is not None:
        module = "dgslam.cli.resume_check" if (tree / "dgslam" / "cli" / "resume_check.py").is_file() \
            else "dgslam.eval.resume_check"
        return [sys.executable, "-m", module, "--kill-at-commit", str(kill[0]), "--stage", kill[1], *args]
    return [sys.executable, str(tree / "scripts" / "run_slam.py"), *args]


def launch(tree: Path, cmd: list[str], log: Path) -> tuple[int, float, str]:
    """Run ``cmd`` in ``tree`` (its stdout and stderr appended to ``log``): (return code, seconds, last stderr line)."""
    log.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with open(log, "a") as fh:
        fh.write("$ " + " ".join(cmd) + "\n")
        fh.flush()
        try:
            p = subprocess.run(cmd, cwd=tree, env=tree_env(tree), stdout=fh, stderr=subprocess.PIPE, text=True,
                               timeout=RUN_TIMEOUT_S)
            rc, err = p.returncode, p.stderr
        except subprocess.TimeoutExpired as e:
            rc, err = 124, f"{e.stderr or ''}\nran past {RUN_TIMEOUT_S:.0f} s"
        fh.write(err if isinstance(err, str) else err.decode(errors="replace"))
    return rc, time.perf_counter() - t0, _last_line(err if isinstance(err, str) else err.decode(errors="replace"))


def read_metrics(out: Path) -> dict:
    try:
        return json.loads((out / "metrics.json").read_text())
    except (OSError, ValueError):
        return {}


def fresh(out: Path) -> Path:
    """``out`` emptied (a run folder of this script's), its log file beside it removed."""
    if out.exists():
        shutil.rmtree(out)
    out.with_suffix(".log").unlink(missing_ok=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    return out


def run_once(tree: Path, spec: RunSpec, overrides: tuple[str, ...], out: Path) -> RunResult:
    """One uninterrupted run of ``spec`` on ``tree`` into ``out``."""
    fresh(out)
    rc, s, err = launch(tree, run_command(tree, spec.config, overrides, out), out.with_suffix(".log"))
    m = read_metrics(out)
    if rc == 0 and m.get("status") != "done":
        rc, err = 1, f"metrics.json status {m.get('status')!r}"
    return RunResult(out, rc, s, error="" if rc == 0 else f"exit {rc}: {err}", metrics=m)


def run_killed_and_resumed(spec: RunSpec, overrides: tuple[str, ...], out: Path, kill_at: int) -> RunResult:
    """``spec`` on the working tree, killed inside its ``kill_at``-th checkpoint commit (state.pkl half written),
    resumed and killed inside the resume's ``kill_at``-th commit (after the rename, before the old blobs are
    collected), resumed to the end. Fails unless both kills happened and the end reports 2 resumes."""
    fresh(out)
    log, total = out.with_suffix(".log"), 0.0
    for i, stage in enumerate(("torn", "uncollected")):
        cmd = run_command(ROOT, spec.config, overrides, out, resume=i > 0, kill=(kill_at, stage))
        rc, s, err = launch(ROOT, cmd, log)
        total += s
        if rc != -9 or not (out / "checkpoint" / "state.pkl").is_file():
            return RunResult(out, 1, total, error=f"the {stage} kill at commit {kill_at} did not happen (exit {rc}, "
                             f"checkpoint {'there' if (out / 'checkpoint').is_dir() else 'missing'}): {err}")
    rc, s, err = launch(ROOT, run_command(ROOT, spec.config, overrides, out, resume=True), log)
    m = read_metrics(out)
    if rc == 0 and (m.get("status") != "done" or m.get("resumes") != 2):
        rc, err = 1, f"status {m.get('status')!r}, resumes {m.get('resumes')!r} (expected done, 2)"
    return RunResult(out, rc, total + s, error="" if rc == 0 else f"exit {rc}: {err}", metrics=m)


# ---------------------------------------------------------------------------------------------------- the check
@dataclass
class Check:
    """One check's settings and state (the reference tree is made on first need)."""

    sha: str
    cache: Path
    quick: bool
    rerun_ref: bool
    keep: bool
    extra: tuple[str, ...]
    ref_tree: Optional[Path] = None
    data: dict = field(default_factory=dict)  # data spec -> (folder, fingerprint)
    runs: dict = field(default_factory=dict)  # (tree label, run name) -> RunResult

    def sub(self, root: Path, name: str) -> Path:
        return root / ("quick" if self.quick else "") / name

    def folder(self, spec: Union[Synthetic, Folder]) -> tuple[Path, str]:
        if spec not in self.data:
            path = generate(spec, self.cache) if isinstance(spec, Synthetic) else spec.path.resolve()
            self.data[spec] = (path, fingerprint(path))
        return self.data[spec]

    def overrides(self, spec: RunSpec) -> tuple[str, ...]:
        return (*spec.overrides, *data_overrides(self.folder(spec.data)[0]), *self.extra)

    def key(self, spec: RunSpec) -> dict:
        return {"ref": self.sha, "run": spec.name, "config": spec.config, "overrides": list(self.overrides(spec)),
                "data": self.folder(spec.data)[1], "host": host_key()}

    def ref(self, spec: RunSpec) -> RunResult:
        """The reference tree's run of ``spec``: from the cache when its key matches, else run (and cached)."""
        if ("ref", spec.name) in self.runs:
            return self.runs["ref", spec.name]
        out = self.sub(self.cache / self.sha, spec.name)
        meta, key = out.with_suffix(".json"), self.key(spec)
        old = json.loads(meta.read_text()) if meta.is_file() else {}
        if not self.rerun_ref and old.get("key") == key and (out / "metrics.json").is_file():
            r = RunResult(out, 0, old["seconds"], cached=True, metrics=read_metrics(out))
        else:
            if old and old.get("key") != key:
                say(f"{spec.name}: the cached reference was made with other inputs or on another host; running again")
            meta.unlink(missing_ok=True)
            if self.ref_tree is None:
                self.ref_tree = make_ref_tree(self.sha)
                check_imports_own(self.ref_tree)
                say(f"reference tree: {self.ref_tree} (git archive {self.sha[:12]})")
            say(f"{spec.name}: reference run ...")
            r = run_once(self.ref_tree, spec, self.overrides(spec), out)
            if r.rc == 0:
                meta.write_text(json.dumps({"key": key, "seconds": r.seconds}, indent=1))
        self.runs["ref", spec.name] = r
        return r

    def new(self, spec: RunSpec) -> RunResult:
        """The working tree's run of ``spec`` (once per check)."""
        if ("new", spec.name) not in self.runs:
            say(f"{spec.name}: working-tree run ...")
            out = self.sub(self.cache / "work", spec.name)
            self.runs["new", spec.name] = run_once(ROOT, spec, self.overrides(spec), out)
        return self.runs["new", spec.name]

    def close(self) -> None:
        if self.ref_tree is not None and not self.keep:
            shutil.rmtree(self.ref_tree, ignore_errors=True)
        elif self.ref_tree is not None:
            say(f"reference tree kept: {self.ref_tree}")


def say(msg: str) -> None:
    print(f"[check_same] {msg}", file=sys.stderr, flush=True)


def ate(r: Optional[RunResult]) -> Optional[float]:
    v = (r.metrics if r is not None else {}).get("ate_rmse_m")
    return v if isinstance(v, (int, float)) else None


def metric_ignores(case: Case, overrides: tuple[str, ...]) -> dict:
    """The metrics.json patterns not compared for ``case`` run with ``overrides``."""
    pipelined = not any(o.replace(" ", "") == "slam.pipelined=false" for o in overrides)
    return {**IGNORED_METRICS, **(PIPELINED_IGNORED if pipelined else {}),
            **(RESUME_IGNORED if case.kind == "resume" else {})}


def faults_problem(m: dict) -> Optional[str]:
    """Why a fault run's metrics do not show a loss and a relocalisation (None when they do)."""
    lost, reloc = m.get("frames_lost") or 0, m.get("relocalisations") or 0
    if lost >= 1 and reloc >= 1:
        return None
    return f"frames_lost {lost}, relocalisations {reloc}: the run did not lose tracking and relocalise"


def check_case(chk: Check, case: Case) -> dict:
    """Run ``case`` on both trees (cached reference) and compare: a row of the table."""
    row: dict = {"case": case.name, "kind": case.kind, "run": case.run.name, "config": case.run.config,
                 "overrides": list(case.run.overrides), "status": "identical", "problems": []}
    ref = chk.ref(case.run)
    new = chk.new(case.run)
    tested = new
    if case.kind == "resume":
        say(f"{case.name}: working-tree run killed twice and resumed ...")
        tested = run_killed_and_resumed(case.run, chk.overrides(case.run),
                                        chk.sub(chk.cache / "work", f"{case.name}_killed"), case.kill_at)
    row.update(ref_seconds=ref.seconds, ref_cached=ref.cached, new_seconds=tested.seconds,
               ate_ref_m=ate(ref), ate_new_m=ate(tested), ref_out=str(ref.out), new_out=str(tested.out))
    for label, r in (("reference", ref), ("working tree", new), ("killed and resumed", tested)):
        if r.rc != 0:
            row["problems"].append(f"{label} run failed: {r.error} (log: {r.out.with_suffix('.log')})")
    if row["problems"]:
        row["status"] = "failed"
        return row
    ignore = metric_ignores(case, chk.overrides(case.run))
    row["compare"] = compare_runs(ref.out, tested.out, ignore)
    if case.kind == "resume":
        row["compare_new"] = compare_runs(new.out, tested.out, ignore)
    if case.kind == "faults":
        for label, r in (("reference", ref), ("working tree", new)):
            why = faults_problem(r.metrics)
            if why:
                row["problems"].append(f"{label}: {why}")
    same = all(c["same"] for c in row["compare"].values()) and all(
        c["same"] for c in row.get("compare_new", {}).values())
    row["status"] = "identical" if same and not row["problems"] else ("different" if not same else "failed")
    return row


def cell(row: dict, kind: str) -> str:
    if row["status"] in ("skipped", "failed") and "compare" not in row:
        return row["status"]
    a = row["compare"][kind]["same"]
    b = row.get("compare_new", {}).get(kind, {"same": True})["same"]
    return "same" if a and b else "DIFF" + ("" if not a or not row.get("compare_new") else " (vs new)")


def _cm(v) -> str:
    return "-" if v is None else f"{100 * v:.3f}"


def table(rows: list[dict]) -> str:
    """The markdown table of the rows and, under it, one line per difference or problem."""
    lines = ["| case | traj | map | metrics | ATE ref (cm) | ATE new (cm) | seconds ref / new |",
             "|---|---|---|---|---|---|---|"]
    notes = []
    for r in rows:
        if r["status"] == "skipped":
            lines.append(f"| {r['case']} | skipped | skipped | skipped | - | - | - |")
            notes.append(f"{r['case']}: skipped: {r['why']}")
            continue
        secs = f"{r['ref_seconds']:.0f}{' (cached)' if r['ref_cached'] else ''} / {r['new_seconds']:.0f}"
        lines.append(f"| {r['case']} | {cell(r, 'traj')} | {cell(r, 'map')} | {cell(r, 'metrics')} | "
                     f"{_cm(r.get('ate_ref_m'))} | {_cm(r.get('ate_new_m'))} | {secs} |")
        for against, comp in (("ref", r.get("compare", {})), ("new uninterrupted", r.get("compare_new", {}))):
            for kind, c in comp.items():
                if not c["same"]:
                    notes.append(f"{r['case']} {kind} (vs {against}): {describe(kind, c)}")
        notes += [f"{r['case']}: {p}" for p in r["problems"]]
    return "\n".join(lines + ([""] + notes if notes else []))


def skip_reason(case: Case) -> Optional[str]:
    if isinstance(case.run.data, Folder) and not case.run.data.path.is_dir():
        return f"{case.run.data.path} is not there"
    return None


def parse_args(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog="See the module docstring for the cases.")
    ap.add_argument("ref", metavar="REF_COMMIT", help="the commit to compare against (any git revision)")
    ap.add_argument("--quick", action="store_true", help="the same cases on short, small clips (a few minutes)")
    ap.add_argument("--cases", default=None, help="comma-separated subset of the cases (default: all)")
    ap.add_argument("--cache", type=Path, default=ROOT / "output" / "check_same",
                    help="where the reference outputs, the generated inputs and the working tree's outputs go")
    ap.add_argument("--rerun-ref", action="store_true", help="run the reference again even when it is cached")
    ap.add_argument("--keep", action="store_true", help="keep the reference tree (its path is printed)")
    ap.add_argument("--json", type=Path, default=None, help="write the table (and every difference) as JSON")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="an override for every run")
    return ap.parse_args(argv)


def select(all_cases: list[Case], names: Optional[str]) -> list[Case]:
    if not names:
        return all_cases
    known = {c.name: c for c in all_cases}
    want = [n.strip() for n in names.split(",") if n.strip()]
    bad = [n for n in want if n not in known]
    if bad:
        raise ValueError(f"--cases: unknown {', '.join(bad)} (known: {', '.join(known)})")
    return [known[n] for n in want]


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        sha = resolve_ref(args.ref)
        chosen = select(cases(args.quick), args.cases)
        if any("=" not in s for s in args.set):
            raise ValueError("--set: expected KEY=VALUE")
        check_imports_own(ROOT)
    except (ValueError, RuntimeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    chk = Check(sha, args.cache.resolve(), args.quick, args.rerun_ref, args.keep, tuple(args.set))
    say(f"reference {sha[:12]} ({args.ref}) vs the working tree {ROOT}{' (quick)' if args.quick else ''}")
    rows, t0 = [], time.perf_counter()
    try:
        for case in chosen:
            why = skip_reason(case)
            if why:
                say(f"{case.name}: skipped ({why})")
                rows.append({"case": case.name, "status": "skipped", "why": why, "problems": []})
                continue
            t = time.perf_counter()
            try:
                rows.append(check_case(chk, case))
            except RuntimeError as e:
                rows.append({"case": case.name, "status": "failed", "problems": [str(e)], "ref_seconds": 0.0,
                             "ref_cached": False, "new_seconds": 0.0})
            rows[-1]["case_seconds"] = time.perf_counter() - t
            say(f"{case.name}: {rows[-1]['status']} ({rows[-1]['case_seconds']:.0f} s)")
    finally:
        chk.close()
    identical = all(r["status"] in ("identical", "skipped") for r in rows)
    print(table(rows))
    print(f"\n{'IDENTICAL' if identical else 'NOT IDENTICAL'}: {sum(r['status'] == 'identical' for r in rows)} of "
          f"{len(rows)} cases identical, {sum(r['status'] == 'skipped' for r in rows)} skipped "
          f"({time.perf_counter() - t0:.0f} s)")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        report = {"ref": sha, "ref_arg": args.ref, "tree": str(ROOT), "quick": args.quick, "identical": identical,
                  "ignored_metrics": IGNORED_METRICS, "pipelined_ignored": PIPELINED_IGNORED,
                  "removed_metrics": {k: v[1] for k, v in REMOVED_METRICS.items()}, "added_metrics": ADDED_METRICS,
                  "resume_ignored": RESUME_IGNORED, "rows": rows}
        args.json.write_text(json.dumps(report, indent=1, default=str))
    return 0 if identical else 1


if __name__ == "__main__":
    sys.exit(main())
