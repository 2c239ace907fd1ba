"""What one lane carries between blocks of steps, and how its vector field is observed.

Shared by every step scheme (:mod:`.fixed`, :mod:`.auto`): the state is integrated in the
:class:`~blfdsc_jax.model.closed_loop.State` form of 21 scalar leaves (``closed_loop.as_vec3``).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp

from ..model import closed_loop
from ..model.closed_loop import State
from . import metrics


class Carry(NamedTuple):
    """What passes between chunks of blocks: state, FSAL derivative, accumulators, trajectory buffer."""

    x: State  # Vec3 form (closed_loop.as_vec3): 21 scalars per lane
    k1: State  # Vec3 form
    acc: metrics.Acc
    traj: Any  # State of (n_blocks + 1, 3) arrays when recording, else None
    ctl: Any = None  # StepControl with dt = "auto", else None


def field(p, ref):
    """ẋ = f(t, x) of one lane."""
    return lambda t, x: closed_loop.vector_field(t, x, p, ref)


def f_obs(p, ref):
    """(t, x) -> (ẋ, observation): one evaluation of the hierarchy serves both."""
    def f_obs(t, x):
        tm = closed_loop.terms(t, x, p, ref)
        return closed_loop.derivative(x, tm, p), metrics.observe(t, x, tm, p, ref)

    return f_obs


def initial(p, cfg, t_avg_from):
    """State (Vec3 form), its derivative and the accumulators after the t = 0 sample."""
    ref, dtype = cfg.reference, jnp.dtype(cfg.dtype)
    x0 = closed_loop.as_vec3(closed_loop.initial_state(p, ref))  # integrated as 21 scalars
    t0 = jnp.asarray(0.0, dtype)
    tm = closed_loop.terms(t0, x0, p, ref)
    k1 = closed_loop.derivative(x0, tm, p)
    obs0 = metrics.observe(t0, x0, tm, p, ref)
    acc = metrics.update(metrics.init(obs0, dtype), obs0, t0, t_avg_from, p.gains.k_theta)
    return x0, k1, acc


