"""The fixed-step scheme: classical RK4 at one step for every lane (the card's scheme).

Every step is ``timing.dt``; the time is computed from the step index, shared by all lanes, so
the reference trajectory is evaluated once per step for the whole batch.  The steps run in blocks
of ``block``; the numerical certificate (:mod:`.certificate`) runs at the start of every block and
once more after the last step, i.e. at t = 0, B dt, 2 B dt, ... and at the horizon.  Horizon, step
and step count are traced (:class:`~blfdsc_jax.sim.config.Timing`): one compilation serves all.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..model import params as P
from . import certificate, extrema, metrics, record
from .carry import Carry, field, f_obs, initial
from .config import Program, Timing
from .rk4 import rk4_step


def n_block_calls(n_steps: int, block: int) -> int:
    """Blocks ``advance`` runs for ``n_steps`` steps: the step blocks plus the closing check."""
    return -(-n_steps // block) + 1


def lane_functions(prog: Program):
    """(init, advance, finalize) of one lane; ``advance`` runs blocks [b_start, b_stop).

    Block b certifies the state at t_b = min(b B, n) dt, then takes the steps k = b B ... b B + B - 1
    that are below n (a block past the last step only certifies: :func:`n_block_calls`).
    """
    ref = prog.reference
    dtype = jnp.dtype(prog.dtype)
    B = prog.block

    def time(k, tm: Timing):
        return jnp.minimum(k, tm.n_steps).astype(dtype) * tm.dt  # from the step index, never accumulated

    def t_avg_from(tm: Timing):
        return 0.75 * tm.horizon  # RMS error over the last quarter of the horizon

    def init(p: P.Params, tm: Timing) -> Carry:
        x0, k1, acc, rec = initial(p, ref, dtype, t_avg_from(tm), prog.n_record, tm.n_record)
        return Carry(x0, k1, acc, rec)

    def advance(carry: Carry, p: P.Params, tm: Timing, b_start, b_stop) -> Carry:
        """Blocks [b_start, b_stop); traced bounds and timing, so one compile serves all."""
        f = field(p, ref)
        observe = f_obs(p, ref)
        avg_from = t_avg_from(tm)

        def step(c, k):
            x, k1, acc, rec = c
            live = k < tm.n_steps  # steps past the last one are no-ops (h = 0, a repeated sample)
            h = jnp.where(live, tm.dt, 0.0)
            x = rk4_step(f, time(k, tm), x, h, k1)
            t1 = time(k + 1, tm)
            k1, obs = observe(t1, x)
            folded = acc.alive & obs.finite & live
            acc = metrics.update(acc, obs, x, t1, avg_from, p.gains.k_theta)
            rec = record.take(rec, t1, x, tm.record_every, tm.horizon, acc.alive & live)
            return (x, k1, acc, rec), (t1, *extrema.objective(obs), folded)

        def steps(c: Carry, b) -> Carry:
            ks = b * B + jnp.arange(B, dtype=jnp.int32)
            (x, k1, acc, rec), (ts, phis, dens, folded) = jax.lax.scan(step, (c.x, c.k1, c.acc, c.rec), ks,
                                                                       unroll=min(prog.unroll, B))
            # the block's samples located at once (extrema.add: vectorised over the block)
            acc = metrics.locate(acc, ts, phis, dens, folded, defer=False)
            return Carry(x, k1, acc, rec)

        def block(b, c: Carry) -> Carry:
            acc = certificate.stability_check(c.acc, f, time(b * B, tm), c.x, tm.dt)
            c = c._replace(acc=acc)
            # b is the loop index (never batched), so this is a real branch even under vmap
            return jax.lax.cond(b * B < tm.n_steps, steps, lambda c, b: c, c, b)

        return jax.lax.fori_loop(b_start, b_stop, block, carry)

    def finalize(carry: Carry, p: P.Params, tm: Timing):
        out = metrics.finalize(carry.acc, p, ref, tm.n_steps, tm.dt, jnp.asarray(False))
        return out, carry.rec

    return init, advance, finalize
