"""The fixed-step scheme: classical RK4 at one step for every lane (the card's scheme).

Every step is ``cfg.step``; the time is computed from the step index, shared by all lanes, so the
reference trajectory is evaluated once per step for the whole batch.  The numerical certificate
(:mod:`.certificate`) runs between blocks of ``cfg.block`` steps.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..model import closed_loop, params as P
from . import certificate, metrics
from .carry import Carry, field, f_obs, initial
from .config import SimConfig
from .rk4 import rk4_step


def lane_functions(cfg: SimConfig):
    """(init, advance, finalize) of one lane (fixed ``dt``); ``advance`` runs blocks [b_start, b_stop).

    Every step is ``cfg.step``; the time is computed from the step index, shared by all lanes, so
    the reference trajectory is evaluated once per step for the whole batch.  ``dt = "auto"`` is
    :func:`blfdsc_jax.sim.auto.batch_functions`.
    """
    ref = cfg.reference
    dt = cfg.step
    dtype = jnp.dtype(cfg.dtype)
    B = cfg.block
    t_avg_from = 0.75 * cfg.n_steps * dt  # RMS error over the last quarter of the horizon

    def time(k):
        return k.astype(dtype) * jnp.asarray(dt, dtype)  # from the step index, never accumulated

    def init(p: P.Params) -> Carry:
        x0, k1, acc = initial(p, cfg, t_avg_from)
        acc = certificate.stability_check(acc, field(p, ref), jnp.asarray(0.0, dtype), x0, jnp.asarray(dt, dtype))
        traj = None
        if cfg.record:
            traj = jax.tree_util.tree_map(lambda a: jnp.zeros((cfg.n_blocks + 1,) + a.shape, a.dtype).at[0].set(a),
                                          closed_loop.as_arrays(x0))
        return Carry(x0, k1, acc, traj)

    def advance(carry: Carry, p: P.Params, b_start, b_stop) -> Carry:
        """Blocks [b_start, b_stop) of B RK4 steps each; traced bounds, so one compile serves all."""
        f = field(p, ref)
        observe = f_obs(p, ref)

        def step(c, k):
            x, k1, acc = c
            x = rk4_step(f, time(k), x, jnp.asarray(dt, dtype), k1)
            t1 = time(k + 1)
            k1, obs = observe(t1, x)
            return (x, k1, metrics.update(acc, obs, t1, t_avg_from, p.gains.k_theta)), None

        def block(b, c: Carry) -> Carry:
            ks = b * B + jnp.arange(B, dtype=jnp.int32)
            (x, k1, acc), _ = jax.lax.scan(step, (c.x, c.k1, c.acc), ks, unroll=min(cfg.unroll, B))
            acc = certificate.stability_check(acc, f, time((b + 1) * B), x, jnp.asarray(dt, dtype))
            traj = c.traj
            if cfg.record:
                traj = jax.tree_util.tree_map(lambda buf, a: buf.at[b + 1].set(a), traj, closed_loop.as_arrays(x))
            return Carry(x, k1, acc, traj)

        return jax.lax.fori_loop(b_start, b_stop, block, carry)

    def finalize(carry: Carry, p: P.Params):
        return metrics.finalize(carry.acc, closed_loop.as_arrays(carry.x), p, cfg), carry.traj

    return init, advance, finalize


