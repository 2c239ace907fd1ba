import atexit
import os
import shutil
import sys
import tempfile

import pytest

# A cold, private compilation cache for this session (blfdsc_jax.cache), set before the package is
# imported; subprocesses inherit it, so a program compiled by one test is loaded by the next.
# pytest-xdist workers inherit the controller's (one cache for the whole run).
if "BLFDSC_TEST_KEEP_CACHE" not in os.environ and "PYTEST_XDIST_WORKER" not in os.environ:
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="blfdsc-test-jax-cache-")
    atexit.register(shutil.rmtree, os.environ["JAX_COMPILATION_CACHE_DIR"], True)
# Every process of the session sees the same two host devices, set the same way: the workers, and
# the CLI commands, scripts and README snippets they start in fresh interpreters (which inherit
# this). JAX's compilation cache keys a program by the process's device topology and its XLA_FLAGS,
# so a program compiled by one of them is loaded by all the others; a subprocess started with one
# device (a plain `blfdsc simulate` uses the first device only and asks for no others) would
# compile every program again (measured: the simulate tests' RK4 program, 8 s, twice).
if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()

import blfdsc_jax  # noqa: E402,F401  (enables float64)
from blfdsc_jax.sim.devices import use_cpu_devices  # noqa: E402

# The suite runs on two host devices, as the CLI does on this project's 2-core machines, so every
# batched rollout below goes through the sharded path; test_devices.py compares it with one device.
N_TEST_DEVICES = use_cpu_devices(2)

sys.path.insert(0, os.path.dirname(__file__))


def pytest_collection_modifyitems(session, config, items):
    """In one process (``-n 0``) the README and example-file checks run last: their fresh
    interpreters (snippets, scripts) then load the programs the other tests compiled (the session's
    compilation cache and program store) instead of compiling them again.  Under pytest-xdist
    (>= 3.6, ``--dist loadfile``) the scheduler hands out the largest file first whatever this
    order, so there they start at once and the other worker loads what they compiled; keeping
    them last there (``--no-loadscope-reorder``) was measured slower (487 vs 403-415 s on one
    day): the README file's ~60 tests then run alone on one worker at the end."""
    items.sort(key=lambda item: item.nodeid.startswith("tests/test_readme.py"))


@pytest.fixture(scope="session")
def rng():
    import numpy as np

    return np.random.default_rng(20261213)


@pytest.fixture
def drawn_figures(monkeypatch):
    """Every figure the code under test closes (after writing it, so drawn), kept open for inspection."""
    import matplotlib.pyplot as plt

    figs, close = [], plt.close
    monkeypatch.setattr(plt, "close", lambda fig=None: figs.append(fig))
    yield figs
    for fig in figs:
        close(fig)


ESCAPE_CASE = {"theta0": 0.0, "k_zeta": 1.0}
"""Paper gains but k_zeta = 1 on the involute: the filter (11) escapes at t ~ 1.739 s."""


@pytest.fixture(scope="session")
def escape_reference():
    """The independent reference's escape time of :data:`ESCAPE_CASE` (LSODA; its own test |e_f| > 10)."""
    import reference_impl as ref

    r = ref.reference_rollout(dict(ref.PAPER, **ESCAPE_CASE), "involute", 2.0, t_eval=[0.0, 2.0], method="LSODA")
    assert r["status"] == "auxiliary filter escaped"
    return float(r["t_event"])
