"""The benchmark suite of blfdsc_jax (``python -m benchmarks`` or ``python benchmarks/run.py``).

Modules (see README.md, "Code"): ``harness`` (pinning, worker subprocesses, timing, contention,
machine facts, JSON), ``plan`` (constants, quick/full plans), ``project`` (everything that calls
into blfdsc_jax: the project's workers and breakdown, the ``Model`` adapter the others use),
``ceiling``, ``peer_numpy`` (with ``np_model``), ``peer_scipy``, ``peer_numbalsoda``, ``peer_diffrax``, ``accuracy``,
``summary``, ``report``, ``plot``, ``hlo``, and ``suite`` (the driver and command line).
``soa_bench.py`` and ``unroll_bench.py`` are stand-alone A/B scripts.

No module imports NumPy or JAX at import time: the driver pins itself first (``harness``).
"""
