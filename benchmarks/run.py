#!/usr/bin/env python
"""The benchmark suite as a script: ``python benchmarks/run.py [--quick] [--out DIR] [--cores 0,1] [--no-peers]``.

Same as ``python -m benchmarks``; the suite itself is the package ``benchmarks`` (``suite.py``
and the modules it imports).  This file is also what the driver re-executes after pinning and what
its worker subprocesses run (``harness.RUN_SCRIPT``).
"""

import os
import sys

if __name__ == "__main__":
    # run as a script: import the package from the repository root, not this folder's modules
    sys.path[0] = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    from benchmarks.suite import main

    sys.exit(main())
