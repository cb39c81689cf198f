"""The ``dgslam`` command: one entry point for the project's tools, each the same as its script.

=====================  =====================================  ===========================
command                what                                   script (a thin wrapper)
=====================  =====================================  ===========================
``dgslam run``         run DG-SLAM on a sequence              ``scripts/run_slam.py``
``dgslam eval``        ATE / RPE / reconstruction / render    ``scripts/eval.py``
``dgslam view``        open a run folder in the browser       ``scripts/view_run.py``
``dgslam sweep``       a grid of runs on Ray                  ``scripts/sweep.py``
``dgslam synth``       render a synthetic dynamic sequence    ``scripts/make_synthetic.py``
=====================  =====================================  ===========================
"""
from __future__ import annotations

import importlib
import sys

COMMANDS = {
    "run": ("dgslam.cli.run", "run DG-SLAM on a sequence and write the run folder"),
    "eval": ("dgslam.cli.eval", "evaluate a trajectory, a mesh or a run folder's renders against ground truth"),
    "view": ("dgslam.cli.view", "open a finished run folder in the browser viewer"),
    "sweep": ("dgslam.cli.sweep", "run every (sequence, variant) of a sweep file as a Ray task"),
    "synth": ("dgslam.cli.synth", "render a synthetic dynamic RGB-D sequence from a preset"),
}


def usage() -> str:
    lines = ["usage: dgslam COMMAND [options]   (dgslam COMMAND --help for each)", "", "commands:"]
    lines += [f"  {name:<7s} {what}" for name, (_, what) in COMMANDS.items()]
    return "\n".join(lines)


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(usage())
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"dgslam: unknown command {name!r}\n\n{usage()}", file=sys.stderr)
        return 2
    module = importlib.import_module(COMMANDS[name][0])
    return int(module.main(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
