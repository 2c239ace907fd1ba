import os
import sys

import pytest

import blfdsc_jax  # noqa: F401  (enables float64)
from blfdsc_jax.sim.devices import use_cpu_devices

# The suite runs on two host devices, as the CLI does on this project's 2-core machines, so every
# batched rollout below goes through the sharded path; test_devices.py compares it with one device.
N_TEST_DEVICES = use_cpu_devices(2)

sys.path.insert(0, os.path.dirname(__file__))


@pytest.fixture(scope="session")
def rng():
    import numpy as np

    return np.random.default_rng(20261213)
