#!/usr/bin/env python
"""Render a synthetic dynamic RGB-D sequence (the same as ``dgslam synth``; see dgslam/cli/synth.py or --help)."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dgslam.cli.synth import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
