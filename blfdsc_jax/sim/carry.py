"""What one lane carries between blocks of steps, and how its vector field is observed.

Shared by every step scheme (:mod:`.fixed`, :mod:`.auto`): the state is integrated in the
:class:`~blfdsc_jax.model.closed_loop.State` form of 21 scalar leaves (``closed_loop.as_vec3``).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp

from ..model import closed_loop
from ..model.closed_loop import State
from . import extrema, metrics, record


class Carry(NamedTuple):
    """What passes between calls of ``advance``: state, FSAL derivative, accumulators, trajectory."""

    x: State  # Vec3 form (closed_loop.as_vec3): 21 scalars per lane
    k1: State  # Vec3 form: f(t, x), reused as the next step's first stage
    acc: metrics.Acc
    rec: Any  # record.Record when recording, else None
    ctl: Any = None  # the scheme's own step control (auto.StepControl), else None


def field(p, ref):
    """ẋ = f(t, x) of one lane."""
    return lambda t, x: closed_loop.vector_field(t, x, p, ref)


def f_obs(p, ref):
    """(t, x) -> (ẋ, observation): one evaluation of the hierarchy serves both."""
    def f_obs(t, x):
        tm = closed_loop.terms(t, x, p, ref)
        return closed_loop.derivative(x, tm, p), metrics.observe(t, x, tm, p, ref)

    return f_obs


def initial(p, ref, dtype, t_avg_from, n_record: int = 0, record_wanted=0):
    """State (Vec3 form), its derivative, the accumulators after the t = 0 sample, and the
    trajectory buffer (``n_record`` slots, the first ``record_wanted`` (traced) of them filled;
    None for 0 slots)."""
    x0 = closed_loop.as_vec3(closed_loop.initial_state(p, ref))  # integrated as 21 scalars
    t0 = jnp.asarray(0.0, dtype)
    k1, obs0 = f_obs(p, ref)(t0, x0)
    acc = metrics.update(metrics.init(obs0, x0, dtype), obs0, x0, t0, t_avg_from, p.gains.k_theta)
    phi, den = extrema.objective(obs0)
    acc = metrics.locate(acc, t0[None], phi[None], den[None], obs0.finite[None], defer=False)
    rec = record.start(x0, n_record, record_wanted, dtype) if n_record else None
    return x0, k1, acc, rec
