#!/usr/bin/env python
"""Open a finished run folder in the browser viewer (the same as ``dgslam view``; see dgslam/cli/view.py or --help)."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dgslam.cli.view import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
