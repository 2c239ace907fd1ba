"""The compiled program of a rollout: the step scheme chosen by the config, vmapped, sharded, jitted.

Configuration is resolved here, before tracing: the :class:`~blfdsc_jax.sim.config.Program` of a
config (its static part) selects the scheme: RK4 at a fixed step (:mod:`.fixed`) or with
``dt = "auto"`` (:mod:`.auto`), or a Rosenbrock method (:mod:`.stiff`).  One compiled
(init, advance, finalize) triple per program and device set.
"""

from __future__ import annotations

import functools

import jax

from . import auto, fixed, stiff, store
from .config import Program, SimConfig
from .devices import mesh


def batch_functions(prog: Program):
    """(init, advance, finalize) of the program on a batch of lanes (leading axis), unjitted."""
    if prog.scheme == "rk4" and prog.auto:
        return auto.batch_functions(prog)
    if prog.scheme != "rk4":
        return stiff.batch_functions(prog)
    init, advance, finalize = fixed.lane_functions(prog)
    return (jax.vmap(init, in_axes=(0, None)), jax.vmap(advance, in_axes=(0, 0, None, None, None)),
            jax.vmap(finalize, in_axes=(0, 0, None)))


@functools.lru_cache(maxsize=32)
def compiled(prog: Program, devices: tuple | None = None):
    """(init, advance, finalize), jit-compiled and vmapped over lanes; cached per program and devices.

    ``init(p, timing)``, ``advance(carry, p, timing, b_start, b_stop)``, ``finalize(carry, p,
    timing)``: the :class:`~blfdsc_jax.sim.config.Timing` numbers and the block bounds are traced,
    so every horizon and step, and a sweep that advances chunks piecewise (progress, interruption),
    share one compilation.  With several ``devices`` the lane axis is split evenly over them with
    ``shard_map`` (each device runs the same vmapped program on its own lanes; inputs must be
    placed with :func:`blfdsc_jax.sim.devices.lane_sharding`).  The traced programs of built-in
    references are kept on disk (:mod:`.store`), on one device or several: a new process loads
    them instead of tracing and lowering again.
    """
    if isinstance(prog, SimConfig):
        prog = prog.program
    from jax.sharding import PartitionSpec as PS

    key = store.program_key(prog)
    # built lazily: a program loaded from the store needs none of its Python functions
    fns = functools.cache(lambda: batch_functions(prog))
    m = mesh(devices) if devices is not None and len(devices) > 1 else None
    lanes, rep = PS("lanes"), PS()
    in_specs = ((lanes, rep), (lanes, lanes, rep, rep, rep), (lanes, lanes, rep))  # init, advance, finalize

    def make(i):
        if m is None:
            return lambda: fns()[i]
        return lambda: jax.shard_map(fns()[i], mesh=m, in_specs=in_specs[i], out_specs=lanes)

    return tuple(store.jit(make(i), name, key, donate=(0,) if name == "advance" else (), mesh=m)
                 for i, name in enumerate(("init", "advance", "finalize")))
