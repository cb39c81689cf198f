"""Run every (sequence, variant) of a sweep file as a Ray task; one JSON and a markdown table of the results.

Examples:
  dgslam sweep configs/sweeps/paper_ablation.yaml --out output/paper_ablation
  dgslam sweep my_sweep.yaml --out output/sweep --address auto            # an existing Ray cluster
  dgslam sweep my_sweep.yaml --out output/sweep --address ray://head:10001
  dgslam sweep my_sweep.yaml --out output/sweep --local                    # no Ray: one run after the other
  dgslam sweep configs/sweeps/paper_bonn.yaml --set data.root=/datasets --out output/paper_bonn

Writes OUT/<variant>/<sequence>/ (a run folder each: metrics.json, report.png, ...), OUT/results.json (every row)
and OUT/results.md (the table, ATE as a ratio to the sweep's reference variant, the mean per variant, and the
figures others published beside ours where the sweep lists them). A failed run is a row with its error; a sequence
whose folder is not under data.root is a row with status missing (not run, not a failure). Running the same command again skips the runs already finished (resumable).
On a cluster, every node needs the project at the same path (or a shared file system) for configs and run folders.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from dgslam.config import ConfigError
from dgslam.sweep import run_tasks
from dgslam.sweep.spec import load_sweep, mean_table, missing_sequence, published_table, results_table
from dgslam.utils.io import write_json_atomic, write_text_atomic


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="dgslam sweep", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("sweep", type=Path, help="sweep file (YAML; see dgslam/sweep/spec.py, configs/sweeps/)")
    ap.add_argument("--out", type=Path, required=True, help="folder of the run folders and results")
    ap.add_argument("--address", default=None,
                    help="an existing Ray cluster: auto or ray://HOST:PORT (default: a local Ray started here)")
    ap.add_argument("--local", action="store_true", help="no Ray: run the tasks one after the other")
    ap.add_argument("--cpus", type=float, default=None, help="CPUs per task (default: the file's resources.cpus, 1)")
    ap.add_argument("--memory-gb", type=float, default=None, help="memory per task, GiB (default: resources.memory_gb)")
    ap.add_argument("--rerun", action="store_true", help="run finished tasks again")
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a config override for every run of the sweep (repeatable), e.g. --set data.root=/datasets")
    args = ap.parse_args(argv)
    try:
        sw = load_sweep(args.sweep)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    sw.set = [*sw.set, *args.set]
    cpus = args.cpus if args.cpus is not None else sw.cpus
    memory = args.memory_gb if args.memory_gb is not None else sw.memory_gb
    tasks = sw.tasks(args.out, threads=max(1, int(cpus)))
    missing = {}
    for t in tasks:
        try:
            why = missing_sequence(t)
        except ConfigError:  # a mistake in this run's keys: the run itself fails with it, in its row
            why = None
        if why is not None:
            missing[(t.variant, t.sequence)] = {"variant": t.variant, "sequence": t.sequence, "status": "missing",
                                                "error": why, "ate_rmse_m": None, "out": t.out}
    if missing:
        names = sorted({k[1] for k in missing})
        print(f"[sweep] {len(names)} sequence(s) not found, reported as missing: {', '.join(names)}", file=sys.stderr)
    args.out.mkdir(parents=True, exist_ok=True)
    rows_so_far: dict[tuple[str, str], dict] = dict(missing)

    def write(rows: list[dict]) -> None:
        pub = published_table(rows, sw)
        write_json_atomic(args.out / "results.json", {"sweep": str(args.sweep), "reference": sw.reference, "rows": rows})
        write_text_atomic(args.out / "results.md", f"# {args.sweep.name}\n\n" + results_table(rows, sw.reference)
                          + "\n\n" + mean_table(rows, sw.reference) + ("\n\n" + pub if pub else "") + "\n")

    order = [(t.variant, t.sequence) for t in tasks]
    tasks = [t for t in tasks if (t.variant, t.sequence) not in missing]

    def on_row(r: dict) -> None:  # results so far, in the sweep's order, after every run
        rows_so_far[(r["variant"], r["sequence"])] = r
        write([rows_so_far[k] for k in order if k in rows_so_far])

    print(f"[sweep] {len(tasks)} runs ({len(sw.sequences)} sequences x {len(sw.variants)} variants) -> {args.out}",
          flush=True)
    rows = run_tasks(tasks, backend="local" if args.local else "ray", address=args.address, cpus=cpus,
                     memory_gb=memory, skip_finished=not args.rerun, on_row=on_row, progress=not args.no_progress)
    rows = [rows_so_far[k] for k in order if k in rows_so_far]  # on_row has seen every row run_tasks returns
    write(rows)
    print(results_table(rows, sw.reference))
    print()
    print(mean_table(rows, sw.reference))
    pub = published_table(rows, sw)
    if pub:
        print()
        print(pub)
    failed = [r for r in rows if r.get("status") not in ("done", "missing")]
    if failed:
        print(f"[sweep] {len(failed)} of {len(rows)} runs did not finish (see their error in {args.out / 'results.md'})",
              file=sys.stderr)
    return 0 if not failed else 1


if __name__ == "__main__":
    sys.exit(main())
