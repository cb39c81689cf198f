import sys

from dgslam.cli import main

sys.exit(main())
