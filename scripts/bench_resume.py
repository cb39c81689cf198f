#!/usr/bin/env python
"""Kill and resume a run at random points, N times over, and count the resumed runs that end identical to a run
never stopped (``traj_est.txt``, ``map.ply`` and ``traj_keyframes.txt`` byte for byte, ``metrics.json`` status done).

Each trial kills the run ``--kills`` times. Each kill is drawn at random: from outside (``SIGKILL`` after a random
time, anywhere in the run: loading, tracking, mapping, a commit), or from inside ``checkpoint.write`` (``state.pkl``
half written, or after its rename before the old blobs are collected) at a random commit; a random half of the
resumed processes run in the sequential order. Then one resume runs to the end. dgslam/cli/resume_check.py does
the driving.

Usage:
  python scripts/bench_resume.py --trials 5 --json output/bench_resume.json
  python scripts/bench_resume.py --sequence ../shared/data/tum_fr1_rpy_400_599 --frames 90 --trials 3 --kills 4
"""
from __future__ import annotations

import argparse
import random
import shutil
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dgslam.cli import resume_check as rc  # noqa: E402
from dgslam.utils.io import write_json_atomic  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SEQ = ROOT.parent / "shared" / "data" / "tum_fr1_rpy_head100"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sequence", type=Path, default=DEFAULT_SEQ, help="a TUM-layout folder (default: fr1/rpy head100)")
    ap.add_argument("--camera", default="fr1", help="data.camera of the sequence (default fr1)")
    ap.add_argument("--frames", type=int, default=90, help="frames of the sequence to run (data.end)")
    ap.add_argument("--trials", type=int, default=5)
    ap.add_argument("--kills", type=int, default=3, help="kills per trial before the final resume")
    ap.add_argument("--checkpoint-every", type=int, default=2, help="output.checkpoint_every (keyframes)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=ROOT / "output" / "bench_resume")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("overrides", nargs="*", metavar="key.sub=value", help="more config overrides")
    args = ap.parse_args(argv)
    if not args.sequence.is_dir():
        print(f"error: --sequence {args.sequence}: not a folder", file=sys.stderr)
        return 2
    seq = args.sequence.resolve()
    config = ROOT / "configs" / "tum" / "tum.yaml"
    ov = [f"data.root={seq.parent}", f"data.sequence={seq.name}", f"data.camera={args.camera}",
          "masks.semantic.provider=none", f"data.end={args.frames}",
          f"output.checkpoint_every={args.checkpoint_every}", *args.overrides]
    rng = random.Random(args.seed)
    shutil.rmtree(args.out, ignore_errors=True)
    ref = args.out / "ref"
    t0 = time.perf_counter()
    r = rc.launch(config, ov, ref, resume=False, fate=rc.Fate("finish"))
    ref_s = time.perf_counter() - t0
    if r.returncode != 0:
        print(f"error: the uninterrupted run failed (rc {r.returncode}): {r.stderr.strip()[-500:]}", file=sys.stderr)
        return 1
    print(f"uninterrupted run: {ref_s:.0f} s, {r.commits_seen} checkpoints committed")
    rows = []
    print(f"{'trial':>5}  {'kills':<60} {'resumes':>7} {'traj':>5} {'map':>5} {'kf':>5}  status")
    for trial in range(args.trials):
        out = args.out / f"trial{trial}"
        kills, failed = [], None
        for k in range(args.kills):
            how = rng.choice(["outside", "outside", "torn", "uncollected"])
            fate = (rc.Fate("outside", seconds=rng.uniform(2.0, 0.6 * ref_s), sequential=rng.random() < 0.5)
                    if how == "outside" else rc.Fate(how, commits=rng.randint(1, 4), sequential=rng.random() < 0.5))
            resume = rc.committed(out) is not None
            res = rc.launch(config, ov, out, resume=resume, fate=fate)
            label = f"{how}@{fate.seconds:.0f}s" if how == "outside" else f"{how}@{fate.commits}"
            kills.append(label + ("(seq)" if fate.sequential else "") + ("" if res.killed else "(ended)"))
            if not res.killed and res.returncode != 0:
                failed = f"{label}: rc {res.returncode}: {res.stderr.strip()[-300:]}"
                break
            if not res.killed:  # finished before its kill
                break
        if failed is None and rc.same_outputs(ref, out)["status"] != "done":
            res = rc.launch(config, ov, out, resume=rc.committed(out) is not None, fate=rc.Fate("finish"))
            if res.returncode != 0:
                failed = f"final resume: rc {res.returncode}: {res.stderr.strip()[-300:]}"
        same = rc.same_outputs(ref, out)
        ok = failed is None and same["traj"] and same["map"] and same["keyframes"] and same["status"] == "done"
        rows.append({"trial": trial, "kills": kills, **same, "identical": ok, "error": failed})
        print(f"{trial:>5}  {' '.join(kills):<60} {same['resumes']:>7} {str(same['traj']):>5} {str(same['map']):>5} "
              f"{str(same['keyframes']):>5}  {same['status']}" + (f"  {failed}" if failed else ""))
    n_ok = sum(r["identical"] for r in rows)
    print(f"\n{n_ok} of {len(rows)} killed-and-resumed runs identical to the uninterrupted run "
          f"({sum(len(r['kills']) for r in rows)} kills, {sum(r['resumes'] for r in rows)} resumes)")
    if args.json is not None:
        write_json_atomic(args.json, {"sequence": str(seq), "frames": args.frames, "seed": args.seed,
                                      "reference_s": ref_s, "rows": rows, "identical": n_ok, "trials": len(rows)})
    return 0 if n_ok == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
