"""``python -m blfdsc_jax.cli``: the ``blfdsc`` command."""

import sys

from . import main

sys.exit(main())
