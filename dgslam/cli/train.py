"""Train the front end's update operator (the DROID network) on the project's dynamic sequences.

Examples:
  python scripts/train_update.py configs/train/tiny.yaml --out output/train_tiny
  python scripts/train_update.py configs/train/cpu_small.yaml --out output/train_small optim.steps=4000
  python scripts/train_update.py configs/train/cpu_small.yaml --out output/train_small --resume
  python scripts/train_update.py configs/train/finetune_droid.yaml model.init_from=/path/droid.pth --out output/ft

Every checkpoint DIR/*.pth loads as the front end's weights: frontend.weights=DIR/model.pth (scripts/run_slam.py,
scripts/bench_tracking.py --frontend weights=DIR/model.pth). Keys: dgslam/train/config.py.
"""
from __future__ import annotations

import argparse
import shlex
import sys

from dgslam.config import ConfigError, load_typed
from dgslam.train.config import TrainConfig
from dgslam.train.loop import TrainError, train
from dgslam.utils.cli import add_override_argument


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(prog="train_update.py", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("config", help="training config (configs/train/*.yaml)")
    add_override_argument(ap)
    ap.add_argument("--out", required=True, help="output folder (checkpoints, logs)")
    ap.add_argument("--resume", action="store_true", help="continue the run in --out from its last.pth")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_intermixed_args(argv)
    try:
        cfg = load_typed(TrainConfig, args.config, args.overrides)
        val = train(cfg, args.out, resume=args.resume, progress=not args.no_progress,
                    command="python scripts/train_update.py " + " ".join(shlex.quote(a) for a in argv))
    except (ConfigError, TrainError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"trained model in {args.out}/model.pth; validation: "
          + ", ".join(f"{k} {v:.4g}" for k, v in val.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
