"""blfdsc_jax: where the BLF-DSC quadrotor controller's stability conditions hold, and what the
closed loop does there (Dasgupta, Basu Roy, Bhasin, "Barrier-Lyapunov Function based Dynamic
Surface Control of Quad-Rotorcraft").

Layout (imports point one way, down this list): :mod:`.model` (parameters, references, vehicle
and control laws) → :mod:`.analysis` (Theorem 1's conditions) → :mod:`.sim` (step schemes,
metrics, certificate, devices, rollouts) → :mod:`.study` (study files, sweeps, datasets, plots)
→ :mod:`.cli` (the ``blfdsc`` command).

Importing the package enables JAX's 64-bit mode: float64 is the default precision of every
documented entry point (the attitude loop is stiff and the barrier sensitive); pass
``dtype="float32"`` to opt out per call.  It also switches on JAX's persistent compilation cache
(:mod:`blfdsc_jax.cache`; ``BLFDSC_NO_CACHE=1`` turns it off), so a program compiles once per machine.
And it asks JAX for one CPU (host) device per core before JAX starts, so that a batched rollout
uses every core (:func:`blfdsc_jax.sim.devices.claim_cores`; ``BLFDSC_CPU_DEVICES=1`` keeps JAX's
single CPU device, ``off`` leaves JAX's settings alone).
"""

import jax

jax.config.update("jax_enable_x64", True)

from . import cache as _cache  # noqa: E402
from .sim import devices as _devices  # noqa: E402

CPU_DEVICES = _devices.claim_cores()
"""The CPU devices asked of JAX at import (one per core by default), None where nothing was asked."""
from .sim.devices import use_cpu_devices  # noqa: E402

COMPILATION_CACHE = _cache.enable()
"""The persistent compilation cache's directory (None when off); see :mod:`blfdsc_jax.cache`."""

from .provenance import __version__  # noqa: E402

from .model.params import (CANONICAL_NAMES, DEFAULTS, PRESETS, Params, ParameterError,  # noqa: E402
                           make_params, per_axis)
from .model.references import REFERENCES, Reference, get_reference  # noqa: E402
from .model.closed_loop import State, vector_field, initial_state  # noqa: E402
from .sim.config import STATUS, SimConfig  # noqa: E402
from .sim.rollout import Result, initial_pitch_error, rollout  # noqa: E402
from .study.spec import Study, StudyError, load_study  # noqa: E402
from .study.engine import run_study  # noqa: E402
from .study.dataset import load_results  # noqa: E402
from .study.frontier import frontier, load_frontier  # noqa: E402

__all__ = [
    "CANONICAL_NAMES", "DEFAULTS", "PRESETS", "Params", "ParameterError", "make_params", "per_axis",
    "REFERENCES", "Reference", "get_reference", "State", "vector_field", "initial_state",
    "STATUS", "Result", "SimConfig", "initial_pitch_error", "rollout", "Study", "StudyError", "load_study",
    "run_study", "load_results", "frontier", "load_frontier", "use_cpu_devices", "__version__",
]
