#!/usr/bin/env python
"""Run DG-SLAM on a sequence and write the run folder (the same as ``dgslam run``; see dgslam/cli/run.py or --help)."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dgslam.cli.run import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
