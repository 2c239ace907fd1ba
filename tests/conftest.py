import atexit
import os
import shutil
import sys
import tempfile

import pytest

# A cold, private compilation cache for this session (blfdsc_jax.cache), set before the package is
# imported; subprocesses inherit it, so a program compiled by one test is loaded by the next.
if "BLFDSC_TEST_KEEP_CACHE" not in os.environ:
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="blfdsc-test-jax-cache-")
    atexit.register(shutil.rmtree, os.environ["JAX_COMPILATION_CACHE_DIR"], True)

import blfdsc_jax  # noqa: E402,F401  (enables float64)
from blfdsc_jax.sim.devices import use_cpu_devices  # noqa: E402

# The suite runs on two host devices, as the CLI does on this project's 2-core machines, so every
# batched rollout below goes through the sharded path; test_devices.py compares it with one device.
N_TEST_DEVICES = use_cpu_devices(2)

sys.path.insert(0, os.path.dirname(__file__))


@pytest.fixture(scope="session")
def rng():
    import numpy as np

    return np.random.default_rng(20261213)
