"""The compiled program of a rollout: the step scheme chosen by the config, vmapped, sharded, jitted.

Configuration is resolved here, before tracing: ``cfg.auto`` selects :mod:`.auto`, else the
fixed-step scheme of :mod:`.fixed`.  One compiled (init, advance, finalize) triple per config and
device set (``lru_cache``).
"""

from __future__ import annotations

import functools

import jax

from . import auto, fixed
from .config import SimConfig
from .devices import mesh


@functools.lru_cache(maxsize=32)
def compiled(cfg: SimConfig, devices: tuple | None = None):
    """(init, advance, finalize), jit-compiled and vmapped over lanes; cached per config and devices.

    ``advance(carry, p, b_start, b_stop)`` takes its block bounds as traced scalars, so a sweep
    that advances chunks piecewise (progress, interruption) compiles it once.  With several
    ``devices`` the lane axis is split evenly over them with ``shard_map`` (each device runs the
    same vmapped program on its own lanes; inputs must be placed with :func:`blfdsc_jax.sim.devices.lane_sharding`).
    """
    if cfg.auto:
        v_init, v_adv, v_fin = auto.batch_functions(cfg)
    else:
        init, advance, finalize = fixed.lane_functions(cfg)
        v_init, v_fin = jax.vmap(init), jax.vmap(finalize)
        v_adv = jax.vmap(advance, in_axes=(0, 0, None, None))
    if devices is not None and len(devices) > 1:
        from jax.sharding import PartitionSpec as PS

        m = mesh(devices)
        lanes, rep = PS("lanes"), PS()
        v_init = jax.shard_map(v_init, mesh=m, in_specs=lanes, out_specs=lanes)
        v_adv = jax.shard_map(v_adv, mesh=m, in_specs=(lanes, lanes, rep, rep), out_specs=lanes)
        v_fin = jax.shard_map(v_fin, mesh=m, in_specs=lanes, out_specs=lanes)
    return jax.jit(v_init), jax.jit(v_adv, donate_argnums=0), jax.jit(v_fin)


