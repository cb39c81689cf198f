#!/usr/bin/env python
"""Evaluate SLAM output against ground truth: ate, rpe, recon, render (the same as ``dgslam eval``; see dgslam/cli/eval.py or --help)."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dgslam.cli.eval import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
