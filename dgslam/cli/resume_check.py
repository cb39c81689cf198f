"""Kill a run and resume it, again and again, and check that it ends with the files of a run never stopped.

The tool behind ``tests/test_resume.py`` and ``scripts/bench_resume.py``. A run is driven through the command line
(``scripts/run_slam.py``, as a user runs it) in a child process, and each child ends in one of these ways
(:class:`Fate`):

* ``outside``: ``SIGKILL`` from this process, after the child has committed ``commits`` checkpoints (or after
  ``seconds``, whichever is set), as ``kill -9`` does;
* ``torn``: the child kills itself inside ``checkpoint.write`` while the new ``state.pkl`` is half written (its
  temporary file holds half the bytes, the rename has not happened), at its ``commits``-th commit;
* ``uncollected``: the child kills itself inside ``checkpoint.write`` after the rename, before the blobs of the
  previous checkpoint are collected, at its ``commits``-th commit;
* ``finish``: the child runs to the end.

The two inner kill points are made by running the child as ``python -m dgslam.cli.resume_check --kill-at-commit N
--stage torn|uncollected RUN_ARGS...``: this module's ``main`` patches the checkpoint writer of that process and then
calls ``dgslam run``'s ``main``. Nothing in the pipeline itself knows about it.
"""
from __future__ import annotations

import argparse
import json
import os
import pickle
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

from dgslam.cli.run import main as run_main
from dgslam.slam import checkpoint

ROOT = Path(__file__).resolve().parents[2]
STAGES = ("torn", "uncollected")


@dataclass(frozen=True)
class Fate:
    """How one child process ends (see the module docstring). ``commits``: checkpoints this child commits before
    it is killed (for ``torn`` and ``uncollected``: the commit it dies in is the ``commits``-th, not counted as
    committed); ``seconds``: for ``outside``, a kill after this long instead."""

    how: str  # outside | torn | uncollected | finish
    commits: int = 2
    seconds: Optional[float] = None
    sequential: bool = False  # slam.pipelined=false for this child


@dataclass
class ChildResult:
    fate: Fate
    returncode: int
    killed: bool  # it died by SIGKILL (ours or its own)
    commits_seen: int  # distinct committed checkpoints seen while it ran
    stderr: str
    seconds: float


def run_command(config: str | os.PathLike, overrides: Sequence[str], out: str | os.PathLike, resume: bool,
                fate: Optional[Fate] = None) -> list[str]:
    """The command line of one child (``scripts/run_slam.py``, or this module's hook for an inner kill)."""
    args = [str(config), *overrides, "--out", str(out), "--no-progress"]
    if fate is not None and fate.sequential:
        args.append("slam.pipelined=false")
    if resume:
        args.append("--resume")
    if fate is not None and fate.how in STAGES:
        return [sys.executable, "-m", "dgslam.cli.resume_check", "--kill-at-commit", str(fate.commits),
                "--stage", fate.how, *args]
    return [sys.executable, str(ROOT / "scripts" / "run_slam.py"), *args]


def committed(out: str | os.PathLike) -> Optional[tuple[int, int, int]]:
    """(position, inode, mtime_ns) of the committed ``state.pkl`` in run folder ``out``; None when there is none."""
    path = Path(out) / "checkpoint" / "state.pkl"
    try:
        st = path.stat()
        position = pickle.loads(path.read_bytes())["position"]
    except (OSError, pickle.UnpicklingError, EOFError, KeyError, TypeError):
        return None
    return int(position), st.st_ino, st.st_mtime_ns


def launch(config, overrides: Sequence[str], out, resume: bool, fate: Fate, env: Optional[dict] = None,
           timeout: float = 900.0) -> ChildResult:
    """Run one child to its fate; its result (``stderr`` is the child's, for the failure messages)."""
    cmd = run_command(config, overrides, out, resume, fate)
    t0 = time.perf_counter()
    err_path = Path(out).parent / f".{Path(out).name}.stderr"
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    seen: set = set()
    before = committed(out)
    killed_by_us = False
    with open(err_path, "w+") as err:
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=err, env=env)
        try:
            while proc.poll() is None:
                c = committed(out)
                if c is not None and c != before:
                    seen.add(c)
                if fate.how == "outside":
                    due = (len(seen) >= fate.commits if fate.seconds is None
                           else time.perf_counter() - t0 >= fate.seconds)
                    if due:
                        proc.send_signal(signal.SIGKILL)
                        killed_by_us = True
                        proc.wait()
                        break
                if time.perf_counter() - t0 > timeout:
                    proc.kill()
                    proc.wait()
                    raise TimeoutError(f"{' '.join(cmd)} ran past {timeout:.0f} s")
                time.sleep(0.02)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        c = committed(out)
        if c is not None and c != before:
            seen.add(c)
        err.seek(0)
        stderr = err.read()
    err_path.unlink(missing_ok=True)
    rc = proc.returncode
    return ChildResult(fate, rc, killed_by_us or rc == -signal.SIGKILL, len(seen), stderr, time.perf_counter() - t0)


def same_outputs(ref: str | os.PathLike, out: str | os.PathLike) -> dict:
    """Byte-for-byte comparison of two finished run folders: ``{traj, map, keyframes, status, resumes}``."""
    ref, out = Path(ref), Path(out)

    def same(name: str) -> bool:
        a, b = ref / name, out / name
        return a.is_file() and b.is_file() and a.read_bytes() == b.read_bytes()

    try:
        m = json.loads((out / "metrics.json").read_text())
    except (OSError, ValueError):
        m = {}
    return {"traj": same("traj_est.txt"), "map": same("map.ply"), "keyframes": same("traj_keyframes.txt"),
            "status": m.get("status"), "resumes": int(m.get("resumes", 0))}


# ------------------------------------------------------------------------------------------------ the inner kill
def _install_kill(stage: str, at_commit: int) -> None:
    """Make this process SIGKILL itself inside its ``at_commit``-th ``checkpoint.write`` at ``stage``."""
    calls = {"n": 0}
    write_state = checkpoint._fsync_write
    collect = checkpoint.BlobStore.collect

    def die() -> None:
        os.kill(os.getpid(), signal.SIGKILL)
        time.sleep(60)  # pragma: no cover - the signal is delivered first

    def fsync_write(path: Path, data: bytes) -> None:
        if path.name == checkpoint.STATE_NAME:
            calls["n"] += 1
            if stage == "torn" and calls["n"] == at_commit:
                tmp = path.with_name(f".{path.name}.{os.getpid()}.torn.tmp")
                with open(tmp, "wb") as f:
                    f.write(data[: len(data) // 2])
                    f.flush()
                die()
        write_state(path, data)

    def collect_then_maybe_die(self, keep):
        if stage == "uncollected" and calls["n"] == at_commit:
            die()
        return collect(self, keep)

    checkpoint._fsync_write = fsync_write
    checkpoint.BlobStore.collect = collect_then_maybe_die


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m dgslam.cli.resume_check",
                                 description="dgslam run, killing itself inside its N-th checkpoint commit (tests)")
    ap.add_argument("--kill-at-commit", type=int, required=True, metavar="N")
    ap.add_argument("--stage", choices=STAGES, required=True)
    args, rest = ap.parse_known_args(argv)
    _install_kill(args.stage, args.kill_at_commit)
    return run_main(rest)


if __name__ == "__main__":
    sys.exit(main())
