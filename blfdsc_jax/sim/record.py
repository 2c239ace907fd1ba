"""Recording a trajectory: the state at (about) every ``record_every`` seconds, per lane.

A sample is taken at the first step point at or after each grid time t_j = min(j·record_every,
horizon), and its actual time is kept beside it, so the same buffer serves a fixed step, the
batch-synchronous ``dt = "auto"`` and per-lane adaptive steps.  A lane stops recording at its first
event (its metrics freeze there too); the slots it never reached stay NaN.

The buffer's length is static (part of the compiled program) and the number of samples wanted is
not: :func:`blfdsc_jax.sim.config.record_buffer` rounds the length up (at least 1,024, powers of
two), so one compiled program serves every ``record_every`` up to that many samples; the slots
past the wanted count are never written, and :func:`blfdsc_jax.sim.rollout.run_flat` drops them.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp


class Record(NamedTuple):
    t: Any  # (n,) sample times, NaN where not reached
    x: Any  # State (Vec3 form) of (n,) leaves
    j: Any  # int32: the next slot
    n: Any  # int32: the samples wanted (<= the buffer's length)


def start(x0, n: int, wanted, dtype) -> Record:
    """A buffer of ``n`` slots holding x(0) at t = 0, of which the first ``wanted`` (traced) are filled."""
    nan = jnp.full((n,), jnp.nan, dtype)
    t = nan.at[0].set(0.0)
    x = jax.tree_util.tree_map(lambda a: jnp.full((n,), jnp.nan, a.dtype).at[0].set(a), x0)
    return Record(t, x, jnp.asarray(1, jnp.int32), jnp.minimum(jnp.asarray(wanted, jnp.int32), n))


def take(rec: Record | None, t, x, spacing, horizon, alive) -> Record | None:
    """Record (t, x) in the next slot if its grid time has been reached and the lane is alive."""
    if rec is None:
        return None
    n = rec.t.shape[0]
    j = jnp.minimum(rec.j, n - 1)
    grid = jnp.minimum(rec.j.astype(t.dtype) * spacing, horizon)
    due = (rec.j < rec.n) & alive & (t >= grid * (1 - 1e-12) - 1e-15)

    def put(buf, v):
        return buf.at[j].set(jnp.where(due, v, buf[j]))

    return Record(put(rec.t, t), jax.tree_util.tree_map(put, rec.x, x), rec.j + due.astype(jnp.int32), rec.n)
