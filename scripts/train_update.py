#!/usr/bin/env python
"""Train the front end's update operator on the project's dynamic sequences (the same as ``dgslam train``; see dgslam/cli/train.py or --help)."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dgslam.cli.train import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
