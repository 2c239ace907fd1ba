"""``python -m benchmarks [--quick] [--out DIR] [--cores 0,1] [--no-peers]``: the benchmark suite."""

import sys

from .suite import main

sys.exit(main(prog="python -m benchmarks"))
