"""Runs of ``dgslam run`` as tasks: one (sequence, variant) = one subprocess writing one run folder.

The one way this project runs a grid: ``scripts/sweep.py`` (on Ray, :func:`run_tasks` with ``backend="ray"``) and
``scripts/bench_slam.py`` / the other benchmark scripts (one after the other, ``backend="local"``, so their timings
are not shared with another run) both build :class:`Task` s and call :func:`run_tasks`.

A task's row (:func:`row_from_run`) is read from its run folder's ``metrics.json``; a task whose process fails keeps
its error in the row (``status: failed``, ``error``: the end of its output). A task whose folder already holds a
finished run of the same command (``task.json`` equal, ``metrics.json`` status ``done``) is not run again
(:func:`finished_row`), which makes a sweep resumable.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Optional

from tqdm import tqdm

from dgslam.utils.io import write_json_atomic

ROOT = Path(__file__).resolve().parents[2]
TASK_FILE = "task.json"


@dataclass
class Task:
    """One run: ``dgslam run CONFIG OVERRIDES --ablation A ... --out OUT``.

    ``threads``: OMP/MKL threads of its environment (None = inherited); ``timeout_s``: seconds before it is stopped
    (a failed row).
    """

    sequence: str
    variant: str
    config: str
    overrides: list[str] = field(default_factory=list)
    ablations: list[str] = field(default_factory=list)
    out: str = ""
    timeout_s: float = 7200.0
    threads: Optional[int] = None
    cli_args: list[str] = field(default_factory=list)  # further options of ``dgslam run`` (e.g. --viewer 0)

    def command(self, python: str = sys.executable) -> list[str]:
        cmd = [python, "-m", "dgslam.cli.run", self.config, *self.overrides]
        for a in self.ablations:
            cmd += ["--ablation", a]
        return cmd + [*self.cli_args, "--out", self.out, "--no-progress"]

    def identity(self) -> dict:
        """What makes two tasks the same run (the interpreter and thread count do not)."""
        return {"config": self.config, "overrides": list(self.overrides), "ablations": list(self.ablations),
                "out": self.out, "cli_args": list(self.cli_args)}


def row_from_run(task: Task, out: Path) -> dict:
    """A result row of ``task`` from its run folder (metrics fields None where the run wrote none)."""
    row = {"variant": task.variant, "sequence": task.sequence, "ate_rmse_m": None, "acc_cm": None, "comp_cm": None,
           "comp_ratio": None, "psnr": None, "fps": None, "setup_s": None, "peak_mb": None, "frames": None,
           "threads": task.threads, "out": str(out), "command": " ".join(task.command()), "status": None,
           "rpe_rot_deg_median": None, "rpe_trans_m_median": None}
    mpath = out / "metrics.json"
    if mpath.is_file():
        try:
            m = json.loads(mpath.read_text())
        except (OSError, ValueError):
            m = {}
        rec = m.get("recon") or {}
        row.update(ate_rmse_m=m.get("ate_rmse_m"), acc_cm=rec.get("acc_cm"), comp_cm=rec.get("comp_cm"),
                   comp_ratio=rec.get("comp_ratio"), psnr=m.get("psnr"), fps=m.get("fps"), setup_s=m.get("setup_s"),
                   peak_mb=m.get("peak_mb"), frames=m.get("frames"), keyframes=m.get("keyframes"),
                   status=m.get("status"), num_gaussians=m.get("num_gaussians"), mapping=m.get("mapping"),
                   timing_s=m.get("timing_s"), tracking=m.get("tracking"), frames_lost=m.get("frames_lost"),
                   relocalisations=m.get("relocalisations"), ate_sim3_rmse_m=m.get("ate_sim3_rmse_m"),
                   rpe_trans_m_per_s=m.get("rpe_trans_m_per_s"), rpe_rot_deg_per_s=m.get("rpe_rot_deg_per_s"),
                   semantic_prior=m.get("semantic_prior"), rpe_rot_deg_median=m.get("rpe_rot_deg_median"),
                   rpe_trans_m_median=m.get("rpe_trans_m_median"))
    return row


def finished_row(task: Task) -> Optional[dict]:
    """The row of an earlier finished run of the same task in its folder, else None."""
    out = Path(task.out)
    try:
        same = json.loads((out / TASK_FILE).read_text()).get("identity") == task.identity()
        done = json.loads((out / "metrics.json").read_text()).get("status") == "done"
    except (OSError, ValueError, AttributeError):
        return None
    if not (same and done):
        return None
    row = row_from_run(task, out)
    row["skipped"] = True  # finished by an earlier call
    return row


def run_task(task: Task) -> dict:
    """Run ``task`` in a subprocess (from the project root) and return its row; never raises for a failed run."""
    out = Path(task.out)
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / TASK_FILE, {"identity": task.identity(), "task": asdict(task)})
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    if task.threads is not None:
        env.update(OMP_NUM_THREADS=str(task.threads), MKL_NUM_THREADS=str(task.threads))
    t0 = time.perf_counter()
    error = None
    try:
        proc = subprocess.run(task.command(), capture_output=True, text=True, timeout=task.timeout_s, cwd=ROOT, env=env)
        if proc.returncode != 0:
            error = (proc.stderr or proc.stdout)[-2000:] or f"exit code {proc.returncode}"
    except subprocess.TimeoutExpired:
        error = f"timed out after {task.timeout_s:.0f} s"
    except OSError as e:
        error = f"could not start: {e}"
    row = row_from_run(task, out)
    row["wall_s"] = time.perf_counter() - t0
    if error is not None:
        row["status"] = "failed"
        row["error"] = error
    return row


def run_tasks(tasks: Iterable[Task], backend: str = "local", address: Optional[str] = None, cpus: float = 1.0,
              memory_gb: Optional[float] = None, skip_finished: bool = True,
              on_row: Optional[Callable[[dict], None]] = None, progress: bool = True) -> list[dict]:
    """Run every task; rows in the order of ``tasks``.

    ``backend``: ``local`` (one after the other in this process's children) or ``ray`` (each task a Ray task
    requesting ``cpus`` CPUs and ``memory_gb`` GiB; ``address`` None = a local Ray started here, ``auto`` or
    ``ray://HOST:PORT`` = an existing cluster). ``skip_finished``: tasks already finished in their folder are not
    run again. ``on_row``: called with each row as it arrives (e.g. to write the results so far).
    """
    tasks = list(tasks)
    rows: list[Optional[dict]] = [None] * len(tasks)
    todo = []
    for i, t in enumerate(tasks):
        r = finished_row(t) if skip_finished else None
        if r is not None:
            rows[i] = r
            if on_row:
                on_row(r)
        else:
            todo.append(i)
    bar = None
    if progress and todo:
        bar = tqdm(total=len(todo), unit="run", desc=f"runs ({backend})", dynamic_ncols=True)

    def done(i: int, r: dict) -> None:
        rows[i] = r
        if on_row:
            on_row(r)
        if bar is not None:
            bar.set_postfix_str(f"{r['variant']} on {r['sequence']}: {r.get('status')}", refresh=False)
            bar.update(1)

    try:
        if backend == "local":
            for i in todo:
                done(i, run_task(tasks[i]))
        elif backend == "ray":
            _run_ray(tasks, todo, done, address, cpus, memory_gb)
        else:
            raise ValueError(f"unknown backend {backend!r} (local or ray)")
    finally:
        if bar is not None:
            bar.close()
    return [r for r in rows if r is not None]


def _run_ray(tasks: list[Task], todo: list[int], done: Callable[[int, dict], None], address: Optional[str],
             cpus: float, memory_gb: Optional[float]) -> None:
    try:
        import ray
    except ImportError as e:  # a declared dependency, but say what to do
        raise RuntimeError("the ray backend needs the ray package: pip install ray") from e
    started = False
    if not ray.is_initialized():
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=max(int(cpus), os.cpu_count() or 1), include_dashboard=False, log_to_driver=False)
        started = True
    try:
        opts = {"num_cpus": cpus, "max_retries": 0}
        if memory_gb:
            opts["memory"] = int(memory_gb * 2**30)
        remote = ray.remote(run_task).options(**opts)
        pending = {remote.remote(tasks[i]): i for i in todo}
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                i = pending.pop(ref)
                try:
                    r = ray.get(ref)
                except Exception as e:  # noqa: BLE001 - the task itself failed (a worker died, out of memory)
                    r = row_from_run(tasks[i], Path(tasks[i].out))
                    r.update(status="failed", error=f"Ray task failed: {type(e).__name__}: {e}"[-2000:])
                done(i, r)
    finally:
        if started:
            ray.shutdown()
