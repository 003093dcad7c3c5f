"""`python -m benchmarks.paper`: the paper benchmark's command line (benchmarks/paper/cli.py)."""

import sys

from benchmarks.paper.cli import main

sys.exit(main())
