"""Vectorised rollouts: one jit-compiled RK4 ``lax.scan`` per lane, ``vmap``'d at this edge.

>>> import numpy as np, blfdsc_jax as bj
>>> res = bj.rollout({"k_zeta": np.array([5.0, 10.0])}, preset="paper", horizon=1.0)  # doctest: +SKIP
>>> res["final_position_error"].shape                                                   # doctest: +SKIP
(2,)
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import closed_loop, conditions, dsc, integrate, metrics, params as P
from .closed_loop import State
from .integrate import rk4_step
from .references import Reference, get_reference

DEFAULT_DT = 2.5e-5
"""Default step (s): stable for the paper preset over 10 s (RK4 at 1e-4 diverges near t ≈ 4.9 s)."""
DEFAULT_HORIZON = 10.0
DEFAULT_CHECK_EVERY = 200
CERTIFICATE_TOL = 1e-9
"""Largest tolerated RK4 over-amplification |R(dt λ)| − max(1, |e^{dt λ}|) of a linearised mode.
Zero in exact arithmetic for a stable step; 1e-9 absorbs eigenvalue round-off (float64 LAPACK on a
21×21 Jacobian with entries up to ~1e5) without admitting a growth that matters over 1e6 steps
(1e6 · 1e-9 = 1e-3 relative)."""

STATUS = ("ok", "barrier_breached", "filter_escaped", "pitch_exceeded", "numerically_unresolved", "invalid_config")
"""Codes of the ``status`` metric, in order."""


DEFAULT_DT_MAX = 2.5e-4
"""Largest step of ``dt = "auto"`` (s): an accuracy cap, 10x the fixed default (see README)."""
AUTO_SAFETY = 0.8
"""``dt = "auto"`` steps at this fraction of the largest stable step (margin for the stiffness
growing between two spectral checks faster than the cos²θ predictor says)."""
AUTO_MIN_FRACTION = 1e-3
"""A lane of ``dt = "auto"`` that would need a step below ``dt_max`` times this stops and is
reported ``numerically_unresolved`` (``stalled``), instead of running for ever."""


@dataclass(frozen=True)
class SimConfig:
    """Static simulation settings (loop lengths, method choices): changing one recompiles.

    ``dt`` is a fixed RK4 step (rounded down so that horizon/dt is a whole number of blocks) or
    ``"auto"``: each batch steps at ``min(dt_max, safety × the largest stable step of its stiffest
    live lane)``, from the spectra measured at every stability check and, between checks, from how
    cos²θ (which sets the attitude loop's stiffness, K_η/(I cos²θ)) has moved since (see
    :func:`_batch_functions_auto`).
    """

    horizon: float = DEFAULT_HORIZON  # s
    dt: float | str = DEFAULT_DT  # s, rounded so that horizon/dt is an integer; or "auto"
    reference: Reference = field(default_factory=lambda: get_reference("involute"))
    check_every: int = DEFAULT_CHECK_EVERY  # steps between stability checks (and trajectory samples)
    record: bool = False  # keep the state every check_every steps (for plots)
    dtype: str = "float64"
    unroll: int = 1  # lax.scan unroll of the inner RK4 loop
    dt_max: float = DEFAULT_DT_MAX  # s, "auto" only
    safety: float = AUTO_SAFETY  # "auto" only

    def __post_init__(self):
        validate_time(self.horizon, self.dt, self.dt_max)
        if int(self.check_every) < 1:
            raise P.ParameterError(f"check_every must be a positive integer, got {self.check_every!r}")
        if self.dtype not in ("float64", "float32"):
            raise P.ParameterError(f"dtype must be float64 or float32, got {self.dtype!r}")
        if not (isinstance(self.safety, (int, float)) and 0 < self.safety <= 1):
            raise P.ParameterError(f"safety must be in (0, 1], got {self.safety!r}")
        if self.auto and self.record:
            raise P.ParameterError("dt = 'auto' cannot record a trajectory (its sample times differ per lane); "
                                   "plots need a fixed dt")

    @property
    def auto(self) -> bool:
        return isinstance(self.dt, str) and self.dt == "auto"

    @property
    def block(self) -> int:
        """Steps per check block (the stability check and trajectory sample run between blocks)."""
        if self.auto:
            return int(self.check_every)
        return max(1, min(int(self.check_every), int(math.ceil(self.horizon / self.dt))))

    @property
    def n_blocks(self) -> int:
        self._fixed("n_blocks")
        return int(math.ceil(self.horizon / self.dt / self.block - 1e-9))

    @property
    def n_steps(self) -> int:
        """Steps taken: the smallest whole number of blocks with step <= dt."""
        self._fixed("n_steps")
        return self.n_blocks * self.block

    @property
    def step(self) -> float:
        """The step actually taken, horizon / n_steps (<= the requested dt, never larger)."""
        self._fixed("step")
        return self.horizon / self.n_steps

    @property
    def dt_text(self) -> str:
        return f"dt auto <= {self.dt_max:g} s" if self.auto else f"dt {self.step:.3g} s"

    def _fixed(self, what):
        if self.auto:
            raise AttributeError(f"SimConfig.{what} is per lane with dt = 'auto' (see the n_steps metric)")


def validate_time(horizon, dt, dt_max=DEFAULT_DT_MAX):
    """The time rules: horizon > 0; a fixed dt in (0, horizon]; with dt = "auto", dt_max in (0, horizon]."""
    dt_name = "dt"
    if isinstance(dt, str) and dt == "auto":
        dt, dt_name = dt_max, "dt_max"
    for name, v in (("horizon", horizon), (dt_name, dt)):
        if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
            raise P.ParameterError(f"{name} must be a number" + (" or 'auto'" if name == "dt" else "")
                                   + f", got {v!r}")
        if not (math.isfinite(v) and v > 0):
            raise P.ParameterError(f"{name} must be > 0, got {v!r}")
    if dt > horizon:
        raise P.ParameterError(f"{dt_name} must be <= horizon ({horizon}), got {dt!r}")


def _finalize(acc: metrics.Acc, x: State, p: P.Params, cfg: SimConfig, ctl=None) -> dict[str, Any]:
    g, v = p.gains, p.vehicle
    dtype = x.zeta.dtype
    if ctl is None:  # fixed step: every lane reaches the horizon in cfg.n_steps steps
        T = jnp.asarray(cfg.n_steps * cfg.step, dtype)
        n_steps, stalled, dt_min_used = jnp.asarray(cfg.n_steps, jnp.int32), jnp.asarray(False), T / cfg.n_steps
    else:  # dt = "auto": a lane ends at the horizon, at its first event, or stalled
        T, n_steps, stalled, dt_min_used = ctl.t, ctl.n, jnp.isfinite(ctl.t_stall), ctl.h_min
        T = jnp.asarray(T, dtype)
    zd = cfg.reference(T)[0]
    out: dict[str, Any] = {f"final_{n}": getattr(x, n) for n in closed_loop.STATE_NAMES}
    out["t_end"] = T
    out["n_steps"] = n_steps
    out["min_dt"] = dt_min_used
    out["stalled"] = stalled
    out["final_position_error"] = jnp.sqrt(jnp.sum((zd - x.zeta) ** 2))
    out["rms_position_error"] = jnp.where(acc.sq_err_n > 0, jnp.sqrt(acc.sq_err_sum / jnp.maximum(acc.sq_err_n, 1.0)),
                                          jnp.nan)
    out["max_abs_pitch"] = acc.max_abs_theta
    out["max_abs_e_theta"] = acc.max_abs_e_theta
    out["e_theta0"] = acc.e_theta0
    out["barrier_ratio"] = acc.max_abs_e_theta / g.k_theta
    out["min_T_zd"] = acc.min_Tz
    out["max_norm_T_d"] = acc.max_norm_T_d
    out["finite"] = jnp.isinf(acc.t_nonfinite)
    out["t_nonfinite"] = acc.t_nonfinite
    out["filter_escaped"] = jnp.isfinite(acc.t_escape)
    out["t_filter_escaped"] = acc.t_escape
    out["barrier_breached"] = jnp.isfinite(acc.t_breach)
    out["t_barrier_breached"] = acc.t_breach
    # (28)-(31)
    out["c"], out["S_x"], out["S_y"], out["L_z"] = acc.max_norm_T_d, acc.max_abs_Tx, acc.max_abs_Ty, acc.min_Tz
    out["eq19_residual"] = dsc.eq19_residual(g.tau1, g.tau2, g.alpha_tau)
    out["delta_hat"], out["alpha_hat"] = acc.delta_hat, acc.alpha_hat
    out["eps1"], out["eps2"], out["filter_error"] = acc.eps1, acc.eps2, acc.filter_error
    # the two ultimate-bound terms of (53), without their 1/(4 k_τ2), 1/(4 k_τ3) factors
    out["ub_tau1_term"] = (g.tau1 * acc.eps1) ** 2
    out["ub_tau2_term"] = (g.tau2 * acc.eps2) ** 2
    an = conditions.analyse(
        g.k_zeta, v.mass, jnp.min(g.A_eta), g.alpha_zeta, g.gamma_zeta, g.k_theta,
        c=acc.max_norm_T_d, S_x=acc.max_abs_Tx, S_y=acc.max_abs_Ty, L_z=acc.min_Tz,
        delta_hat=acc.delta_hat, alpha_hat=acc.alpha_hat, max_zdd_d=acc.max_zdd_d)
    out.update(an)
    out["blf_held"] = (acc.e_theta0 < g.k_theta) & (out["barrier_ratio"] < 1.0) & ~out["barrier_breached"]
    out["pitch_held"] = acc.max_abs_theta < math.pi / 2
    out["rk4_excess"] = acc.rk4_excess
    out["rk4_stiffness_ratio"] = acc.rk4_stiffness
    event = jnp.minimum(acc.t_breach, acc.t_escape)
    nan_first = acc.t_nonfinite < event  # an escape detected at the blow-up step itself counts as the escape
    out["numerically_resolved"] = ((acc.rk4_excess <= CERTIFICATE_TOL) & ~(jnp.isfinite(acc.t_nonfinite) & nan_first)
                                   & ~stalled)
    positive = jnp.stack([v.mass, v.Ixx, v.Iyy, v.Izz, g.k_zeta, g.alpha_zeta, g.gamma_zeta, jnp.min(g.K_eta),
                          jnp.min(g.A_eta), g.tau1, g.tau2, g.alpha_tau, g.k_theta])
    out["config_valid"] = (jnp.all(positive > 0) & (jnp.abs(p.init.theta0) < math.pi / 2)
                           & (acc.e_theta0 < g.k_theta))
    status = jnp.where(out["pitch_held"], 0, 3)
    status = jnp.where(out["barrier_breached"] | ~out["blf_held"], 1, status)
    status = jnp.where(out["filter_escaped"], 2, status)
    status = jnp.where(out["numerically_resolved"], status, 4)
    out["status"] = jnp.where(out["config_valid"], status, 5).astype(jnp.int32)
    return out


class Carry(NamedTuple):
    """What passes between chunks of blocks: state, FSAL derivative, accumulators, trajectory buffer."""

    x: State  # Vec3 form (closed_loop.as_vec3): 21 scalars per lane
    k1: State  # Vec3 form
    acc: metrics.Acc
    traj: Any  # State of (n_blocks + 1, 3) arrays when recording, else None
    ctl: Any = None  # StepControl with dt = "auto", else None


class StepControl(NamedTuple):
    """Step control of ``dt = "auto"``: one time grid per batch (per device shard).

    ``t``, ``n``, ``h_last``, ``h_min`` have shape (1,) per shard; the rest are per lane.
    """

    t: Any  # the batch's time
    n: Any  # steps taken (int32)
    h_last: Any  # the last step taken (the one the next check certifies)
    h_min: Any  # smallest step taken (the clipped last step excluded)
    h_stab: Any  # per lane: largest stable step at the last spectral check (inf if not measured)
    c2_ref: Any  # per lane: cos²θ at the last spectral check
    t_stall: Any  # per lane: when the lane stalled (needed a step < AUTO_MIN_FRACTION dt_max), else inf


def _lane_functions(cfg: SimConfig):
    """(init, advance, finalize) of one lane (fixed ``dt``); ``advance`` runs blocks [b_start, b_stop).

    Every step is ``cfg.step``; the time is computed from the step index, shared by all lanes, so
    the reference trajectory is evaluated once per step for the whole batch.  ``dt = "auto"`` is
    :func:`_batch_functions_auto`.
    """
    ref = cfg.reference
    dt = cfg.step
    dtype = jnp.dtype(cfg.dtype)
    B = cfg.block
    t_avg_from = 0.75 * cfg.n_steps * dt  # RMS error over the last quarter of the horizon

    def time(k):
        return k.astype(dtype) * jnp.asarray(dt, dtype)  # from the step index, never accumulated

    def init(p: P.Params) -> Carry:
        x0, k1, acc = _initial(p, cfg, t_avg_from)
        acc = metrics.stability_check(acc, _field(p, ref), jnp.asarray(0.0, dtype), x0, jnp.asarray(dt, dtype))
        traj = None
        if cfg.record:
            traj = jax.tree_util.tree_map(lambda a: jnp.zeros((cfg.n_blocks + 1,) + a.shape, a.dtype).at[0].set(a),
                                          closed_loop.as_arrays(x0))
        return Carry(x0, k1, acc, traj)

    def advance(carry: Carry, p: P.Params, b_start, b_stop) -> Carry:
        """Blocks [b_start, b_stop) of B RK4 steps each; traced bounds, so one compile serves all."""
        f = _field(p, ref)
        f_obs = _f_obs(p, ref)

        def step(c, k):
            x, k1, acc = c
            x = rk4_step(f, time(k), x, jnp.asarray(dt, dtype), k1)
            t1 = time(k + 1)
            k1, obs = f_obs(t1, x)
            return (x, k1, metrics.update(acc, obs, t1, t_avg_from, p.gains.k_theta)), None

        def block(b, c: Carry) -> Carry:
            ks = b * B + jnp.arange(B, dtype=jnp.int32)
            (x, k1, acc), _ = jax.lax.scan(step, (c.x, c.k1, c.acc), ks, unroll=min(cfg.unroll, B))
            acc = metrics.stability_check(acc, f, time((b + 1) * B), x, jnp.asarray(dt, dtype))
            traj = c.traj
            if cfg.record:
                traj = jax.tree_util.tree_map(lambda buf, a: buf.at[b + 1].set(a), traj, closed_loop.as_arrays(x))
            return Carry(x, k1, acc, traj)

        return jax.lax.fori_loop(b_start, b_stop, block, carry)

    def finalize(carry: Carry, p: P.Params):
        return _finalize(carry.acc, closed_loop.as_arrays(carry.x), p, cfg), carry.traj

    return init, advance, finalize


def _field(p, ref):
    """ẋ = f(t, x) of one lane."""
    return lambda t, x: closed_loop.vector_field(t, x, p, ref)


def _f_obs(p, ref):
    def f_obs(t, x):
        tm = closed_loop.terms(t, x, p, ref)
        return closed_loop.derivative(x, tm, p), metrics.observe(t, x, tm, p, ref)

    return f_obs


def _initial(p, cfg, t_avg_from):
    """State (Vec3 form), its derivative and the accumulators after the t = 0 sample."""
    ref, dtype = cfg.reference, jnp.dtype(cfg.dtype)
    x0 = closed_loop.as_vec3(closed_loop.initial_state(p, ref))  # integrated as 21 scalars
    t0 = jnp.asarray(0.0, dtype)
    tm = closed_loop.terms(t0, x0, p, ref)
    k1 = closed_loop.derivative(x0, tm, p)
    obs0 = metrics.observe(t0, x0, tm, p, ref)
    acc = metrics.update(metrics.init(obs0, dtype), obs0, t0, t_avg_from, p.gains.k_theta)
    return x0, k1, acc


def _cos2_theta(x):
    return jnp.cos(x.eta[1]) ** 2


def _batch_functions_auto(cfg: SimConfig):
    """(init, advance, finalize) of ``dt = "auto"`` on a batch of lanes (leading axis).

    The lanes of a batch share one time grid, so the reference is evaluated once per step as with a
    fixed step.  Before each step the batch takes

        h = min(dt_max, min over live lanes of safety · h_stab · min(1, cos²θ / cos²θ_check)),

    ``h_stab`` being a lane's largest stable RK4 step on the spectrum of ∂f/∂x at the last check
    (:func:`integrate.max_stable_step`) and the cos²θ ratio the attitude loop's stiffness
    K_η/(I cos²θ) growing since (never credited when it falls; the next check does that); the last
    step lands on the horizon.  Every check certifies, lane by lane, the step just taken and the one
    about to be taken.  A lane that would need a step below ``AUTO_MIN_FRACTION · dt_max`` stalls:
    its metrics freeze there, it no longer sets the step and it is ``numerically_unresolved``.
    Dead lanes (events, NaN) never set the step, so they cannot slow or change the others.  The
    step *is* shared: a lane's result depends on its batch-mates at the integrator-error level,
    which is why a sweep groups lanes by the step they need (``sweep``).
    """
    ref = cfg.reference
    dtype = jnp.dtype(cfg.dtype)
    B = cfg.block
    T = float(cfg.horizon)
    dt_max, safety = float(cfg.dt_max), float(cfg.safety)
    h_floor = dt_max * AUTO_MIN_FRACTION
    t_avg_from = 0.75 * T
    c = lambda v: jnp.asarray(v, dtype)  # noqa: E731

    certify = jax.vmap(metrics.certify, in_axes=(0, 0, 0, None))  # every lane's spectrum, one step

    def lane_init(p):
        x0, k1, acc = _initial(p, cfg, t_avg_from)
        lam, ok = metrics.spectrum(acc, _field(p, ref), c(0.0), x0)
        return x0, k1, acc, lam, ok

    def lane_step(x, k1, acc, p, t, h, t1):
        x1 = rk4_step(_field(p, ref), t, x, h, k1)
        k1n, obs = _f_obs(p, ref)(t1, x1)
        return x1, k1n, metrics.update(acc, obs, t1, t_avg_from, p.gains.k_theta, weight=h)

    def stab(lam, ok):
        return jnp.where(ok, jax.vmap(integrate.max_stable_step)(lam), c(jnp.inf))

    def plan(ctl, acc, x):
        """(h, stalled lanes) for the next step of the batch."""
        want = safety * ctl.h_stab * jnp.minimum(1.0, _cos2_theta(x) / ctl.c2_ref)
        live = acc.alive & ~jnp.isfinite(ctl.t_stall)
        stall = live & ~(want >= h_floor)  # also catches a NaN plan
        h = jnp.minimum(c(dt_max), jnp.min(jnp.where(live & ~stall, want, c(jnp.inf))))
        return h, stall

    def init(p: P.Params) -> Carry:
        x0, k1, acc, lam, ok = jax.vmap(lane_init)(p)
        h_stab = stab(lam, ok)
        ctl = StepControl(t=jnp.zeros((1,), dtype), n=jnp.zeros((1,), jnp.int32), h_last=jnp.zeros((1,), dtype),
                          h_min=jnp.full((1,), jnp.inf, dtype), h_stab=h_stab, c2_ref=_cos2_theta(x0),
                          t_stall=jnp.full_like(h_stab, jnp.inf))
        h0, _ = plan(ctl, acc, x0)
        acc = certify(acc, lam, ok, h0)  # the first step
        return Carry(x0, k1, acc, None, ctl)

    def advance(carry: Carry, p: P.Params, b_start, b_stop) -> Carry:
        def step(cr, _):
            x, k1, acc, ctl = cr
            t = ctl.t[0]
            want, stall = plan(ctl, acc, x)
            moving = t < T
            last = t + want * (1.0 + 1e-9) >= T  # a sliver below 1e-9 steps joins the last step
            # past the horizon h = 0: x + 0·k = x, the same k1 and a zero-weight, repeated sample,
            # so the rest of the block changes nothing (cheaper than selecting the old carry)
            h = jnp.where(moving, jnp.where(last, T - t, want), 0.0)
            t1 = jnp.where(moving & last, c(T), t + h)
            acc = acc._replace(alive=acc.alive & ~stall)
            x, k1, acc = jax.vmap(lane_step, in_axes=(0, 0, 0, 0, None, None, None))(x, k1, acc, p, t, h, t1)
            ctl = ctl._replace(
                t=t1[None], n=ctl.n + moving.astype(jnp.int32),
                h_last=jnp.where(moving & ~last, h, ctl.h_last[0])[None],
                h_min=jnp.where(moving & ~last, jnp.minimum(ctl.h_min[0], h), ctl.h_min[0])[None],
                t_stall=jnp.where(stall, t, ctl.t_stall))
            return (x, k1, acc, ctl), None

        def block(b, cr: Carry) -> Carry:
            n0 = cr.ctl.n[0]
            (x, k1, acc, ctl), _ = jax.lax.scan(step, (cr.x, cr.k1, cr.acc, cr.ctl), None, length=B,
                                                unroll=min(cfg.unroll, B))
            moved = ctl.n[0] > n0
            lam, ok = jax.vmap(lambda a, p, xx: metrics.spectrum(a, _field(p, ref), ctl.t[0], xx))(acc, p, x)
            ok = ok & moved
            h_stab = jnp.where(ok, stab(lam, ok), ctl.h_stab)
            ctl = ctl._replace(h_stab=h_stab, c2_ref=jnp.where(ok, _cos2_theta(x), ctl.c2_ref))
            h_next, _ = plan(ctl, acc, x)
            acc = certify(certify(acc, lam, ok, ctl.h_last[0]), lam, ok & (ctl.t[0] < T), h_next)
            return Carry(x, k1, acc, None, ctl)

        return jax.lax.fori_loop(b_start, b_stop, block, carry)

    def finalize(carry: Carry, p: P.Params):
        ctl = carry.ctl
        n_lanes = ctl.h_stab.shape[0]
        per_lane = lambda v: jnp.broadcast_to(v[0], (n_lanes,))  # noqa: E731
        h_min = jnp.where(jnp.isfinite(ctl.h_min), ctl.h_min, ctl.t)  # a one-step run
        lane = StepControl(t=per_lane(ctl.t), n=per_lane(ctl.n), h_last=per_lane(ctl.h_last),
                           h_min=per_lane(h_min), h_stab=ctl.h_stab, c2_ref=ctl.c2_ref, t_stall=ctl.t_stall)
        fin = jax.vmap(lambda acc, x, p, ctl: _finalize(acc, closed_loop.as_arrays(x), p, cfg, ctl))
        return fin(carry.acc, carry.x, p, lane), None

    return init, advance, finalize


@functools.lru_cache(maxsize=32)
def compiled(cfg: SimConfig, devices: tuple | None = None):
    """(init, advance, finalize), jit-compiled and vmapped over lanes; cached per config and devices.

    ``advance(carry, p, b_start, b_stop)`` takes its block bounds as traced scalars, so a sweep
    that advances chunks piecewise (progress, interruption) compiles it once.  With several
    ``devices`` the lane axis is split evenly over them with ``shard_map`` (each device runs the
    same vmapped program on its own lanes; inputs must be placed with :func:`lane_sharding`).
    """
    if cfg.auto:
        v_init, v_adv, v_fin = _batch_functions_auto(cfg)
    else:
        init, advance, finalize = _lane_functions(cfg)
        v_init, v_fin = jax.vmap(init), jax.vmap(finalize)
        v_adv = jax.vmap(advance, in_axes=(0, 0, None, None))
    if devices is not None and len(devices) > 1:
        from jax.sharding import PartitionSpec as PS

        mesh = _mesh(devices)
        lanes, rep = PS("lanes"), PS()
        v_init = jax.shard_map(v_init, mesh=mesh, in_specs=lanes, out_specs=lanes)
        v_adv = jax.shard_map(v_adv, mesh=mesh, in_specs=(lanes, lanes, rep, rep), out_specs=lanes)
        v_fin = jax.shard_map(v_fin, mesh=mesh, in_specs=lanes, out_specs=lanes)
    return jax.jit(v_init), jax.jit(v_adv, donate_argnums=0), jax.jit(v_fin)


def _mesh(devices):
    from jax.sharding import Mesh

    return Mesh(np.array(devices), ("lanes",))


def lane_sharding(devices):
    """The sharding of a lane-major array split over ``devices`` (leading axis)."""
    from jax.sharding import NamedSharding, PartitionSpec as PS

    return NamedSharding(_mesh(devices), PS("lanes"))


MIN_LANES_PER_DEVICE = 2
"""A device gets at least two lanes: XLA compiles a lane axis of size 1 as a degenerate one
(different fusion, hence different round-off), see :func:`run_flat`."""


def split_plan(n_lanes: int, n_devices: int) -> tuple[int, int]:
    """(devices used, lanes per device) for ``n_lanes`` lanes on up to ``n_devices`` devices."""
    used = max(1, min(n_devices, n_lanes // MIN_LANES_PER_DEVICE))
    per = max(MIN_LANES_PER_DEVICE, -(-n_lanes // used))
    return used, per


class Result(dict):
    """Per-lane metrics (name → NumPy array of the batch shape, vectors with a trailing 3).

    Attributes: ``config`` (:class:`SimConfig`), ``params`` (canonical name → array),
    ``batch_shape``, ``t`` and ``trajectory`` (a :class:`State` of arrays batch + (n, 3)) when
    recorded, ``wall_s``.
    """

    config: SimConfig
    params: dict
    batch_shape: tuple
    t: Any = None
    trajectory: Any = None


def _as_float(v):
    """Numbers become floats; anything else is passed on for :func:`validate_time` to reject."""
    return float(v) if isinstance(v, (int, float, np.number)) and not isinstance(v, bool) else v


def make_config(*, horizon=DEFAULT_HORIZON, dt=DEFAULT_DT, reference="involute", check_every=DEFAULT_CHECK_EVERY,
                record=False, dtype="float64", unroll=1, dt_max=DEFAULT_DT_MAX, safety=AUTO_SAFETY) -> SimConfig:
    if dtype in (np.float64, jnp.float64):
        dtype = "float64"
    elif dtype in (np.float32, jnp.float32):
        dtype = "float32"
    return SimConfig(horizon=_as_float(horizon), dt=_as_float(dt),
                     reference=get_reference(reference), check_every=int(check_every), record=bool(record),
                     dtype=str(dtype), unroll=int(unroll), dt_max=_as_float(dt_max), safety=_as_float(safety))


def lanes_from(values: Mapping[str, Any] | P.Params | None, preset: str | None):
    """Resolve user parameters into broadcast canonical arrays and their batch shape."""
    if isinstance(values, P.Params):
        values = P.from_params(values)
    res = P.broadcast(P.resolve(values, preset=preset))
    return res, P.batch_shape(res)


def run_flat(flat: Mapping[str, np.ndarray], cfg: SimConfig, progress: Callable | None = None,
             segment_s: float = 2.0, devices=None):
    """Run N lanes given flat canonical arrays (leading axis N); returns (metrics, traj) as NumPy.

    The blocks are advanced in segments sized to about ``segment_s`` seconds of wall time;
    ``progress(blocks_done, n_blocks)`` is called after each.  Segmenting never changes results.

    ``devices``: a sequence of JAX devices, a count of local devices, or None for all local devices
    (:func:`blfdsc_jax.devices.lane_devices`).  The lanes are split evenly over them (padded with
    copies of the last lane, whose results are dropped).  Where a lane lands changes its result by
    round-off only (measured ≤ 6e-14 absolute on the paper case, 1 vs 2 host devices), as the batch
    size does: XLA vectorises a lane axis of 8 differently from one of 512 (≤ 1e-15 relative).  A
    lane axis of size 1 is compiled as a degenerate one (different fusion, hence different FMA
    contraction), so every device gets at least two lanes and a single lane runs as two copies.
    """
    import time as _time

    from .devices import lane_devices

    devs = lane_devices(devices)
    n_lanes = len(next(iter(flat.values())))
    used, per = split_plan(n_lanes, len(devs))
    devs = devs[:used]
    total = used * per
    if total > n_lanes:
        idx = np.minimum(np.arange(total), n_lanes - 1)
        flat = {k: np.asarray(v)[idx] for k, v in flat.items()}
    p = P.to_params(flat, dtype=jnp.dtype(cfg.dtype))
    if used > 1:
        p = jax.device_put(p, lane_sharding(devs))
    init, advance, finalize = compiled(cfg, devs if used > 1 else None)
    carry = init(p)
    if cfg.auto:  # progress in thousandths of the horizon (the slowest device's time)
        total, done_blocks, seg = 1000, 0, 1
        while True:
            t0 = _time.perf_counter()
            carry = advance(carry, p, jnp.int32(done_blocks), jnp.int32(done_blocks + seg))
            t_now = float(np.min(np.asarray(carry.ctl.t)))
            el = _time.perf_counter() - t0
            done_blocks += seg
            if t_now >= cfg.horizon:
                break
            if progress is not None:
                progress(min(total - 1, int(1000 * t_now / cfg.horizon)), total)
            if el > 0:
                seg = max(1, int(seg * segment_s / el))
        if progress is not None:
            progress(total, total)
    else:
        done, seg = 0, 1
        while done < cfg.n_blocks:
            stop = min(cfg.n_blocks, done + seg)
            t0 = _time.perf_counter()
            carry = advance(carry, p, jnp.int32(done), jnp.int32(stop))
            jax.block_until_ready(carry.x)
            el = _time.perf_counter() - t0
            n_done = stop - done
            done = stop
            if progress is not None:
                progress(done, cfg.n_blocks)
            if el > 0:  # next segment sized from this one's rate (the first includes compilation)
                seg = max(1, min(cfg.n_blocks, int(n_done * segment_s / el)))
    out, traj = finalize(carry, p)
    out = jax.tree_util.tree_map(lambda a: np.asarray(a)[:n_lanes], out)
    traj = None if traj is None else jax.tree_util.tree_map(lambda a: np.asarray(a)[:n_lanes], traj)
    return out, traj


def rollout(params: Mapping[str, Any] | P.Params | None = None, *, preset: str | None = "paper",
            horizon: float = DEFAULT_HORIZON, dt: float = DEFAULT_DT, reference="involute",
            dtype="float64", check_every: int = DEFAULT_CHECK_EVERY, record: bool = False,
            unroll: int = 1, devices=None, dt_max: float = DEFAULT_DT_MAX) -> Result:
    """Run a batch of closed-loop rollouts and return their per-lane metrics.

    ``params`` maps canonical names (see :mod:`blfdsc_jax.params`) to scalars or arrays; all
    arrays broadcast together into the batch shape (``K_eta``/``A_eta`` take a trailing axis of 3
    or one value).  Names left out take the ``preset``'s values.  No validation error is raised
    for an individual lane: invalid lanes come back with ``config_valid = False`` and
    ``status = "invalid_config"`` (see :data:`STATUS`); a NaN in one lane never touches another.
    ``devices`` (all local devices by default) spreads the lanes, see :func:`run_flat`; it changes
    results by round-off only.  ``dt="auto"`` lets every lane pick its own step from the closed
    loop's stiffness, at most ``dt_max`` (:class:`SimConfig`); the ``n_steps`` and ``min_dt``
    metrics say what it took.
    """
    import time

    cfg = make_config(horizon=horizon, dt=dt, reference=reference, check_every=check_every, record=record,
                      dtype=dtype, unroll=unroll, dt_max=dt_max)
    values, shape = lanes_from(params, preset)
    n = int(np.prod(shape)) if shape else 1
    flat = {k: np.reshape(v, (n,) + ((3,) if k in P.VECTOR_NAMES else ())) for k, v in values.items()}
    t0 = time.perf_counter()
    out, traj = run_flat(flat, cfg, devices=devices)
    wall = time.perf_counter() - t0
    res = Result({k: np.reshape(a, shape + a.shape[1:]) for k, a in out.items()})
    res.config, res.params, res.batch_shape, res.wall_s = cfg, dict(values), shape, wall
    if traj is not None:
        res.trajectory = State(*(np.reshape(a, shape + a.shape[1:]) for a in traj))
        res.t = np.arange(cfg.n_blocks + 1) * cfg.block * cfg.step
    return res


@functools.lru_cache(maxsize=8)
def _initial_step_fn(reference: Reference, dtype: str):
    def one(p):
        x0, _, acc = _initial(p, make_config(reference=reference, dtype=dtype), 1.0)
        lam, ok = metrics.spectrum(acc, _field(p, reference), jnp.asarray(0.0, dtype), x0)
        return jnp.where(ok, integrate.max_stable_step(lam), jnp.nan)

    return jax.jit(jax.vmap(one))


def initial_stable_step(flat: Mapping[str, np.ndarray], reference="involute", dtype="float64",
                        batch: int = 1024) -> np.ndarray:
    """Largest stable RK4 step at t = 0 of each lane (NaN where it cannot be measured).

    What a ``dt = "auto"`` sweep groups its cells by (:func:`blfdsc_jax.sweep.run_study`); runs in
    batches of ``batch`` lanes (the last padded) so that one compilation serves any grid.
    """
    ref = get_reference(reference)
    fn = _initial_step_fn(ref, str(dtype))
    n = len(next(iter(flat.values())))
    out = np.empty(n)
    for lo in range(0, n, batch):
        idx = np.minimum(np.arange(lo, lo + batch), n - 1)
        p = P.to_params({k: np.asarray(v)[idx] for k, v in flat.items()}, dtype=jnp.dtype(dtype))
        out[lo:lo + batch] = np.asarray(fn(p))[: min(batch, n - lo)]
    return out


def initial_pitch_error(params: Mapping[str, Any] | None = None, *, preset: str | None = "paper",
                        reference="involute") -> np.ndarray:
    """|e_θ(0)| = |θ_d(0) − θ(0)| (η_c(0) = η_d(0)) for each lane; must be < k_θ."""
    values, shape = lanes_from(params, preset)
    ref = get_reference(reference)
    p = P.to_params(values)

    def one(p):
        x0 = closed_loop.initial_state(p, ref)
        return jnp.abs(x0.eta_c[1] - x0.eta[1])

    fn = one
    for _ in shape:
        fn = jax.vmap(fn)
    return np.asarray(fn(p))


def validate_single(values: Mapping[str, np.ndarray], reference="involute") -> None:
    """Raise :class:`ParameterError` for the first rule a single run breaks (MODEL.md, issue rules)."""
    problem = P.first_problem(values)
    if problem:
        got = None
        name = problem.split()[0]
        if name in values:
            got = np.asarray(values[name]).tolist()
        raise P.ParameterError(problem + (f", got {got}" if got is not None else ""))
    e0 = float(np.max(initial_pitch_error(values, preset=None, reference=reference)))
    kt = float(np.min(values["k_theta"]))
    if not e0 < kt:
        raise P.ParameterError(
            f"k_theta must exceed the initial pitch error |e_theta(0)| = |theta_d(0) - theta0| = {e0:.4g} "
            f"(barrier constraint |e_theta(0)| < k_theta), got k_theta = {kt:.4g}")



def trajectory_signals(res: Result) -> dict[str, np.ndarray]:
    """Signals derived from a recorded single-lane trajectory: ζ_d, η_d, e_η, η̃ (for Figs. 2-3).

    ``res`` must come from :func:`rollout` with ``record=True`` and a scalar batch shape.
    """
    if res.trajectory is None:
        raise ValueError("trajectory_signals needs rollout(..., record=True)")
    if res.batch_shape:
        raise ValueError("trajectory_signals takes a single-lane result")
    cfg = res.config
    p = P.to_params(res.params, dtype=jnp.dtype(cfg.dtype))
    ref = cfg.reference
    t = jnp.asarray(res.t, cfg.dtype)
    x = State(*(jnp.asarray(a, cfg.dtype) for a in res.trajectory))

    def one(t, x):
        tm = closed_loop.terms(t, x, p, ref)
        return dict(zeta_d=tm.zeta_d, eta_d=tm.eta_d, e_eta=tm.e_eta, eta_tilde=tm.eta_d - x.eta_c, T_d=tm.T_d)

    return jax.tree_util.tree_map(np.asarray, jax.jit(jax.vmap(one))(t, x))
