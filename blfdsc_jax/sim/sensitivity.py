"""Sensitivities: derivatives of a run's smooth metrics with respect to its parameters, by
forward-mode ``jax.jvp`` through the whole rollout (init, every step, finalize) at once.

One direction per parameter name (the tangent is 1 on that parameter in every lane), one
compiled program for every direction (:func:`compiled_sensitivity`).  The step sizes of the
adaptive schemes (RK4's ``dt = "auto"`` from the spectrum, the stiff scheme's controller) and the
certificate are held constant (``stop_gradient``): the derivative is that of the run on its own
step sequence, accurate to the integrator's tolerance.  In the stiff scheme the Jacobian of each
step is held too (a W-method on the tangent; its second derivatives are not traced).  The metrics differentiated are
:data:`SMOOTH`; the others are not smooth functions of the parameters (statuses, flags, counts,
event and sample times are piecewise constant; α̂ is the sup of a ratio whose denominator nearly
vanishes along the run, docs/paper/lemma1.md, and everything derived from it inherits its jumps).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from ..model import params as P
from . import fixed, stiff
from .config import Program, SimConfig
from .schemes import batch_functions

SMOOTH = ("final_position_error", "rms_position_error", "final_zeta", "final_zeta_dot", "final_e_f", "final_eta",
          "final_eta_dot", "final_eta_c", "final_eta_c_dot", "filter_error", "max_abs_pitch", "max_abs_e_theta",
          "barrier_ratio", "min_T_zd", "max_norm_T_d", "c", "S_x", "S_y", "L_z", "rho", "k_theta_star", "eps1", "eps2",
          "delta_hat", "ub_tau1_term", "ub_tau2_term", "e_theta0")
"""Metrics whose derivatives :func:`run_flat_with_sensitivities` returns (``d_<metric>_d_<param>``)."""


def whole_run(prog: Program):
    """``run(p, timing, n_blocks) -> metrics``: a complete rollout in one traced function (no driver:
    the loop runs until the scheme says the run is over)."""
    v_init, v_adv, v_fin = batch_functions(prog)

    def run(p, tm, n_blocks):
        carry = v_init(p, tm)
        if prog.scheme == "rk4" and not prog.auto:
            carry = v_adv(carry, p, tm, jnp.int32(0), n_blocks)
        else:
            def more(c):
                b, carry = c
                if prog.scheme == "rk4":
                    return carry.ctl.t[0] < tm.horizon
                return ~jnp.all(stiff.finished(carry, tm.horizon)) & (b < n_blocks)

            def block(c):
                b, carry = c
                return b + 1, v_adv(carry, p, tm, b, b + 1)

            b, carry = jax.lax.while_loop(more, block, (jnp.int32(0), carry))
            if prog.scheme == "rk4":  # dt auto: the closing check at the horizon
                carry = v_adv(carry, p, tm, b, b + 1)
        return v_fin(carry, p, tm)[0]

    return run


@functools.lru_cache(maxsize=8)
def compiled_sensitivity(prog: Program):
    """jit((p, dp, timing, n_blocks) -> (metrics, tangent metrics)): one direction ``dp`` (a Params
    pytree), given at run time, so one compiled program serves every parameter.  Directions run one
    after the other, not vmapped together: a vmap over tangents multiplied the stiff scheme's
    compile memory past 8 GB (measured), and the primal is cheap beside the compile."""
    from . import store

    def make():
        run = whole_run(prog)

        def with_tangent(p, dp, tm, n_blocks):  # one jvp gives the run and its tangent: the run is traced once
            out, tangent = jax.jvp(lambda p: run(p, tm, n_blocks), (p,), (dp,))
            return out, {k: v for k, v in tangent.items() if k in SMOOTH}

        return with_tangent

    return store.jit(make, "sensitivity", store.program_key(prog))  # a new process loads it, untraced


def direction(p: P.Params, name: str) -> P.Params:
    """The tangent that is 1 on ``name`` in every lane (all three axes for a vector name), 0 elsewhere."""
    return type(p)(*(g._replace(**{f: (jnp.ones_like(v) if f == name else jnp.zeros_like(v))
                                   for f, v in zip(g._fields, g)}) for g in p))


def check_names(names) -> tuple:
    """The parameter names to differentiate with respect to: canonical names, each once.  For
    ``K_eta`` and ``A_eta`` the direction moves the three axes together (the derivative with
    respect to a common value on all three axes)."""
    names = (names,) if isinstance(names, str) else tuple(names)
    for n in names:
        if n not in P.CANONICAL_NAMES:
            raise P.ParameterError(f"sensitivity: unknown parameter {n!r}; known: {', '.join(P.CANONICAL_NAMES)}")
    if len(set(names)) != len(names):
        raise P.ParameterError("sensitivity: a parameter is named twice")
    return names


def run_flat_with_sensitivities(flat, cfg: SimConfig, names, max_blocks: int = 100_000):
    """Metrics of N lanes (flat canonical arrays) and ``d_<metric>_d_<name>`` for every smooth metric.

    Runs on one device, without a progress bar (one traced run); the lanes are padded to a bucket
    like :func:`blfdsc_jax.sim.rollout.run_flat`.  The derivatives of a numerically unresolved lane
    are NaN (its metrics say what it is); invalid lanes are not masked here (the callers,
    :func:`blfdsc_jax.sim.rollout.rollout` and the sweep engine, do it as for a plain run).
    """
    from .devices import bucket

    names = check_names(names)
    n_lanes = len(next(iter(flat.values())))
    per = bucket(n_lanes)
    idx = np.minimum(np.arange(per), n_lanes - 1)
    p = P.to_params({k: np.asarray(v)[idx] for k, v in flat.items()}, dtype=jnp.dtype(cfg.dtype))
    n_blocks = fixed.n_block_calls(cfg.n_steps, cfg.block) if cfg.scheme == "rk4" and not cfg.auto else max_blocks
    fn, tm = compiled_sensitivity(cfg.program), cfg.timing()
    out = None
    for name in names:
        primal, tangent = fn(p, direction(p, name), tm, jnp.int32(n_blocks))
        if out is None:
            out = {k: np.asarray(v)[:n_lanes] for k, v in primal.items()}
        for k, v in tangent.items():
            out[f"d_{k}_d_{name}"] = np.asarray(v)[:n_lanes]
    unresolved = ~np.asarray(out["numerically_resolved"], bool)  # the derivative of a run nobody can trust
    if unresolved.any():
        for k in [k for k in out if k.startswith("d_")]:
            out[k] = np.where(unresolved.reshape((-1,) + (1,) * (out[k].ndim - 1)), np.nan, out[k])
    return out
