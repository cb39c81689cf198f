#!/usr/bin/env python
"""Run a sweep file's (sequence, variant) grid as Ray tasks (the same as ``dgslam sweep``; see dgslam/cli/sweep.py or --help)."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dgslam.cli.sweep import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
