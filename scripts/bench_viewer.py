#!/usr/bin/env python
"""What the live viewer costs a run: the same run with and without ``--viewer`` (issue 15's bound: at most 10 %
slower), alternated (off, on, on, off, ...) so that a drift of the machine's load falls on both.

The page is served but no browser needs to be connected for the cost on the loop (copies, the map snapshot task on
the mapping worker, the viewer thread's encoding); ``--browser`` opens it in headless Chromium during the "on" runs
(selenium + Debian's chromium), which adds the websocket traffic.

Example:
  python scripts/bench_viewer.py --preset walking_xyz --frames 150 --repeats 2 --json output/bench_viewer.json
"""
from __future__ import annotations

import argparse
import socket
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dgslam.sweep.jobs import bench_task, fmt, split_sets, synthetic_job  # noqa: E402
from dgslam.sweep.runner import run_task  # noqa: E402
from dgslam.utils.io import write_json_atomic  # noqa: E402


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _watch(port: int, stop: threading.Event) -> None:
    """Keep a headless Chromium on the page until ``stop``."""
    import shutil
    import urllib.request

    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    while not stop.is_set():  # wait for the page
        try:
            urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=1)
            break
        except OSError:
            time.sleep(0.5)
    opts = webdriver.ChromeOptions()
    opts.binary_location = shutil.which("chromium")
    for a in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--use-angle=swiftshader",
              "--enable-unsafe-swiftshader"):
        opts.add_argument(a)
    drv = webdriver.Chrome(service=Service(executable_path=shutil.which("chromedriver")), options=opts)
    try:
        drv.get(f"http://127.0.0.1:{port}/")
        stop.wait()
    finally:
        drv.quit()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="walking_xyz")
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--repeats", type=int, default=2, help="pairs of runs (default 2: off, on, on, off)")
    ap.add_argument("--browser", action="store_true", help="a headless Chromium watches the page during 'on' runs")
    ap.add_argument("--set", action="append", default=[], metavar="key=value")
    ap.add_argument("--out", type=Path, default=Path("output/bench_viewer"))
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    slam_sets, gen_sets = split_sets(args.set)
    name, cfg, ov = synthetic_job(args.preset, args.frames, slam_sets, gen_sets)
    order = []
    for i in range(args.repeats):
        order += [False, True] if i % 2 == 0 else [True, False]
    rows = []
    for i, on in enumerate(order):
        task = bench_task("full", name, cfg, ov, args.out / f"{'on' if on else 'off'}_{i}", 7200)
        stop, th = threading.Event(), None
        if on:
            port = _free_port()
            task.cli_args = ["--viewer", str(port)]
            if args.browser:
                th = threading.Thread(target=_watch, args=(port, stop), daemon=True)
                th.start()
        print(f"[bench_viewer] run {i + 1}/{len(order)}: viewer {'on' if on else 'off'} ...", flush=True)
        row = run_task(task)
        stop.set()
        if th is not None:
            th.join(timeout=30)
        row["viewer"] = on
        rows.append(row)
        if row.get("status") != "done":
            print(f"[bench_viewer]   FAILED: {row.get('error', '')[-500:]}", flush=True)
    off = [r["fps"] for r in rows if not r["viewer"] and r.get("fps")]
    on = [r["fps"] for r in rows if r["viewer"] and r.get("fps")]
    print(f"\n{name}, {args.frames} frames{' (a browser on the page)' if args.browser else ''}\n")
    print("| viewer | frames/s per run | mean frames/s | ATE (cm) |\n|---|---|---|---|")
    for label, flag, v in (("off", False, off), ("on", True, on)):
        ates = [r["ate_rmse_m"] * 100 for r in rows if r["viewer"] == flag and r.get("ate_rmse_m") is not None]
        print(f"| {label} | {', '.join(f'{x:.3f}' for x in v)} | {fmt(sum(v) / len(v) if v else None, '.3f')} | "
              f"{', '.join(f'{a:.2f}' for a in ates)} |")
    if off and on:
        print(f"\non / off rate: {(sum(on) / len(on)) / (sum(off) / len(off)):.3f}")
    if args.json:
        write_json_atomic(args.json, rows)
    return 0 if all(r.get("status") == "done" for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
