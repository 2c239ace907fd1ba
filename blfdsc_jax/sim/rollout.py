"""The public rollout API: canonical parameters in, per-lane metrics out (NumPy).

>>> import numpy as np, blfdsc_jax as bj
>>> res = bj.rollout({"k_zeta": np.array([5.0, 10.0])}, preset="paper", horizon=1.0)  # doctest: +SKIP
>>> res["final_position_error"].shape                                                   # doctest: +SKIP
(2,)

The batch axis appears only here: the lanes are flattened, split over devices
(:mod:`.devices`), run through one compiled program (:func:`.schemes.compiled`) and reshaped back.
"""

from __future__ import annotations

import functools
from typing import Any, Callable, Mapping

import jax
import jax.numpy as jnp
import numpy as np

from ..model import closed_loop, params as P
from ..model.closed_loop import State
from ..model.references import Reference, get_reference
from . import certificate, fixed, metrics, rk4, stiff
from .carry import field, initial
from .config import DEFAULT_CHECK_EVERY, DEFAULT_HORIZON, STATUS, SimConfig, make_config
from .devices import lane_devices, lane_sharding, split_plan, warn_if_cores_idle
from .schemes import compiled


class Result(dict):
    """Per-lane metrics (name → NumPy array of the batch shape, vectors with a trailing 3).

    Attributes: ``config`` (:class:`SimConfig`), ``params`` (canonical name → array, ``K_eta`` and
    ``A_eta`` as :class:`blfdsc_jax.per_axis`, so the mapping can be edited and passed back),
    ``batch_shape``, ``t`` and ``trajectory`` (a :class:`State` of arrays batch + (n, 3)) when
    recorded, ``wall_s``.
    """

    config: SimConfig
    params: dict
    batch_shape: tuple
    t: Any = None
    trajectory: Any = None


def lanes_from(values: Mapping[str, Any] | P.Params | None, preset: str | None):
    """Resolve user parameters into broadcast canonical arrays and their batch shape."""
    if isinstance(values, P.Params):
        values = P.from_params(values)
    res = P.broadcast(P.resolve(values, preset=preset))
    return res, P.batch_shape(res)


MAX_ATTEMPTS = 2_000_000
"""The stiff scheme's step attempts per run at most; a lane still running then is unresolved."""


def progress_units(cfg: SimConfig) -> int:
    """The ``total`` that :func:`run_flat` reports progress against: block calls with a fixed RK4
    step, thousandths of the horizon otherwise."""
    return 1000 if cfg.auto or cfg.stiff else fixed.n_block_calls(cfg.n_steps, cfg.block)


def run_flat(flat: Mapping[str, np.ndarray], cfg: SimConfig, progress: Callable | None = None,
             segment_s: float = 2.0, devices=None):
    """Run N lanes given flat canonical arrays (leading axis N); returns (metrics, traj) as NumPy.

    The blocks are advanced in segments sized to about ``segment_s`` seconds of wall time;
    ``progress(blocks_done, n_blocks)`` is called after each.  Segmenting never changes results.

    ``devices``: a sequence of JAX devices, a count of local devices, or None for all local devices
    (:func:`blfdsc_jax.sim.devices.lane_devices`).  The lanes are split evenly over them, each
    device's share padded to a bucketed size (:func:`blfdsc_jax.sim.devices.split_plan`) with
    copies of the last lane, whose results are dropped.  A lane's numbers depend on the batch it
    runs in (its size, the device count) by round-off only: ~1e-15 of each quantity between 1, 4
    and 512 lanes (``tests/test_rollout.py`` holds them to 1e-12), ≤ 6e-14 m on the paper case
    between 1 and 2 devices; a single lane runs as one (no copy).
    """
    import time as _time

    devs = lane_devices(devices)
    if devices is None:
        warn_if_cores_idle(devs)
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
    init, advance, finalize = compiled(cfg.program, devs if used > 1 else None)
    tm = cfg.timing()
    carry = init(p, tm)

    def run(b0, b1):
        nonlocal carry
        carry = advance(carry, p, tm, jnp.int32(b0), jnp.int32(b1))
        jax.block_until_ready(carry.x)

    if cfg.stiff:  # per-lane steps: run until every lane is done, dead or stalled
        units, done, seg = progress_units(cfg), 0, 1
        while done * cfg.block < MAX_ATTEMPTS:
            t0 = _time.perf_counter()
            run(done, done + seg)
            done += seg
            fin = stiff.finished_on_host(carry, cfg.horizon)
            el = _time.perf_counter() - t0
            if fin[:n_lanes].all():
                break
            if progress is not None:
                t_now = float(np.min(np.where(fin, cfg.horizon, np.asarray(carry.ctl.t))))
                progress(min(units - 1, int(units * t_now / cfg.horizon)), units)
            if el > 0:
                seg = max(1, int(seg * segment_s / el))
        if progress is not None:
            progress(units, units)
    elif cfg.auto:  # progress in thousandths of the horizon (the slowest device's time)
        units, done, seg = progress_units(cfg), 0, 1
        while True:
            t0 = _time.perf_counter()
            run(done, done + seg)
            done += seg
            t_now = float(np.min(np.asarray(carry.ctl.t)))
            el = _time.perf_counter() - t0
            if t_now >= cfg.horizon:
                break
            if progress is not None:
                progress(min(units - 1, int(units * t_now / cfg.horizon)), units)
            if el > 0:
                seg = max(1, int(seg * segment_s / el))
        run(done, done + 1)  # the closing check at the horizon
        if progress is not None:
            progress(units, units)
    else:
        n_calls = progress_units(cfg)
        done, seg = 0, 1
        while done < n_calls:
            stop = min(n_calls, done + seg)
            t0 = _time.perf_counter()
            run(done, stop)
            el = _time.perf_counter() - t0
            n_done, done = stop - done, stop
            if progress is not None:
                progress(done, n_calls)
            if el > 0:  # next segment sized from this one's rate (the first includes compilation)
                seg = max(1, min(n_calls, int(n_done * segment_s / el)))
    out, rec = finalize(carry, p, tm)
    out = mask_invalid(jax.tree_util.tree_map(lambda a: np.asarray(a)[:n_lanes], out),
                       invalid_reasons({k: np.asarray(v)[:n_lanes] for k, v in flat.items()}, cfg.reference))
    if rec is not None:
        k = cfg.n_record  # the buffer may be longer (config.record_buffer): its tail is never written
        rec = (np.asarray(rec.t)[:n_lanes, :k],
               State(*(np.stack([np.asarray(c)[:n_lanes, :k] for c in v], axis=-1) for v in rec.x)))
    return out, rec


def rollout(params: Mapping[str, Any] | P.Params | None = None, *, preset: str | None = "paper",
            horizon: float = DEFAULT_HORIZON, dt: float | str | None = None, reference="involute",
            dtype="float64", check_every: int = DEFAULT_CHECK_EVERY, record: bool = False,
            unroll: int = 1, devices=None, dt_max: float | None = None, record_every: float | None = None,
            scheme: str = "rk4", rtol: float | None = None, atol: float | None = None,
            sample_dt: float | None = None, progress: Callable | None = None,
            sensitivities: tuple = ()) -> Result:
    """Run a batch of closed-loop rollouts and return their per-lane metrics.

    ``params`` maps canonical names (see :mod:`blfdsc_jax.model.params`) to scalars or arrays; all
    arrays broadcast together into the batch shape (an array is always lanes; ``K_eta``/``A_eta``
    take one value per Euler axis only as :class:`blfdsc_jax.per_axis`).  Names left out take the ``preset``'s values.  No validation error is raised
    for an individual lane: an invalid lane comes back with ``status = "invalid_config"``, its
    rule in ``invalid_reason``, and metrics that carry no information (NaN, False, 0:
    :func:`mask_invalid`); a NaN in one lane never touches another.
    ``devices`` (all local devices by default) spreads the lanes, see :func:`run_flat`; it changes
    results by round-off only.  ``scheme``: ``"rk4"`` (default: fixed ``dt``, 2.5e-5 s unless
    given, or ``dt="auto"``: every batch picks its step from the closed loop's stiffness, at most
    ``dt_max``) or ``"stiff"`` (an L-stable Rosenbrock method, :mod:`blfdsc_jax.sim.stiff`:
    per-lane adaptive steps with ``rtol``/``atol`` by default, or a fixed ``dt``; metrics sampled
    every ``sample_dt`` s from its dense output; defaults ``rtol`` 1e-7, ``atol`` 1e-9, ``sample_dt``
    1e-3 s, given with ``scheme="rk4"`` they are refused, as ``dt_max`` is with a fixed ``dt``:
    :func:`blfdsc_jax.sim.config.check_unused`); the ``n_steps`` and ``min_dt`` metrics say what
    it took.  ``record=True`` keeps the trajectory: ``res.t`` (batch + (n,)) and
    ``res.trajectory`` (a State of batch + (n, 3) arrays), 1001 samples over the horizon or one
    every ``record_every`` s; :func:`trajectory_signals` derives ζ_d, η_d, e_η, η̃ and T_d from it.
    ``progress(done, total)`` is called as the run advances (:func:`run_flat`).

    ``sensitivities=("k_zeta", "theta0", ...)`` also returns ``d_<metric>_d_<name>`` for the smooth
    metrics (:data:`blfdsc_jax.sim.sensitivity.SMOOTH`), by forward-mode jvp through the whole run
    (:mod:`blfdsc_jax.sim.sensitivity`; one device, no progress, no trajectory).
    """
    import time

    cfg = make_config(horizon=horizon, dt=dt, reference=reference, check_every=check_every, record=record,
                      dtype=dtype, unroll=unroll, dt_max=dt_max, record_every=record_every, scheme=scheme,
                      rtol=rtol, atol=atol, sample_dt=sample_dt)
    values, shape = lanes_from(params, preset)
    n = int(np.prod(shape)) if shape else 1
    cfg.check_record_memory(n)  # every lane's trajectory buffer together, before anything runs
    flat = {k: np.reshape(v, (n,) + ((3,) if k in P.VECTOR_NAMES else ())) for k, v in values.items()}
    t0 = time.perf_counter()
    if sensitivities:
        from .sensitivity import run_flat_with_sensitivities

        if record:
            raise P.ParameterError("sensitivities: not with record=True (one traced run computes them)")
        out, traj = run_flat_with_sensitivities(flat, cfg, sensitivities), None
        out = mask_invalid(out, invalid_reasons(flat, cfg.reference))
    else:
        out, traj = run_flat(flat, cfg, devices=devices, progress=progress, segment_s=0.5 if progress else 2.0)
    wall = time.perf_counter() - t0
    res = Result({k: np.reshape(a, shape + a.shape[1:]) for k, a in out.items()})
    res.config, res.params, res.batch_shape, res.wall_s = cfg, P.as_input(values), shape, wall
    if traj is not None:
        t, x = traj
        res.t = np.reshape(t, shape + t.shape[1:])
        res.trajectory = State(*(np.reshape(a, shape + a.shape[1:]) for a in x))
    return res


@functools.lru_cache(maxsize=8)
def _initial_step_fn(reference: Reference, dtype: str):
    def one(p):
        x0, _, acc, _ = initial(p, reference, jnp.dtype(dtype), 1.0)
        lam, ok = certificate.spectrum(acc, field(p, reference), jnp.asarray(0.0, dtype), x0)
        return jnp.where(ok, rk4.max_stable_step(lam), jnp.nan)

    return jax.jit(jax.vmap(one))


def initial_stable_step(flat: Mapping[str, np.ndarray], reference="involute", dtype="float64",
                        batch: int = 1024) -> np.ndarray:
    """Largest stable RK4 step at t = 0 of each lane (NaN where it cannot be measured).

    What a ``dt = "auto"`` sweep groups its cells by (:func:`blfdsc_jax.study.engine.cell_order`); runs in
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
    return pitch_error_of(values, shape, reference)


def pitch_error_of(values: Mapping[str, np.ndarray], shape: tuple, reference="involute") -> np.ndarray:
    """:func:`initial_pitch_error` of values already resolved and broadcast to ``shape``."""
    try:
        fn = _pitch_error_fn(reference, len(shape))
    except TypeError:  # an unhashable user reference: compiled for this call only
        fn = _pitch_error_fn.__wrapped__(reference, len(shape))
    if len(shape) == 1 and shape[0] > 1:  # lanes padded like a rollout's: few shapes, few compiles
        from .devices import bucket

        n = shape[0]
        idx = np.minimum(np.arange(bucket(n)), n - 1)
        return np.asarray(fn(P.to_params({k: np.asarray(v)[idx] for k, v in values.items()})))[:n]
    return np.asarray(fn(P.to_params(values)))


@functools.lru_cache(maxsize=32)
def _pitch_error_fn(reference: str, ndim: int):
    """jit(vmap^ndim(|e_θ(0)|)): one compiled call (kept in the program store and the compilation
    cache), not the op-by-op dispatch of the initial state's trigonometry (measured 2.4 s of a 9 s
    warm ``blfdsc simulate``)."""
    from . import store

    ref = get_reference(reference)

    def make():
        def one(p):
            x0 = closed_loop.initial_state(p, ref)
            return jnp.abs(x0.eta_c[1] - x0.eta[1])

        fn = one
        for _ in range(ndim):
            fn = jax.vmap(fn)
        return fn

    key = store.reference_key(ref)
    return store.jit(make, "pitch_error", None if key is None else f"reference={key},ndim={ndim}")


def validate_single(values: Mapping[str, np.ndarray], reference="involute") -> None:
    """Raise :class:`ParameterError` for the first rule a single run breaks (:data:`P.RULES`, then the
    barrier constraint |e_θ(0)| < k_θ of (27))."""
    problem = P.first_problem(values)
    if problem:
        got = None
        name = problem.split()[0]
        if name in values:
            got = np.asarray(values[name]).tolist()
        raise P.ParameterError(problem + (f", got {got}" if got is not None else ""))
    e0 = float(np.max(pitch_error_of(values, P.batch_shape(values), reference)))
    kt = float(np.min(values["k_theta"]))
    if not e0 < kt:
        raise P.ParameterError(
            f"k_theta must exceed the initial pitch error |e_theta(0)| = |theta_d(0) - theta0| = {e0:.4g} "
            f"(barrier constraint |e_theta(0)| < k_theta), got k_theta = {kt:.4g}")


BARRIER_RULE = "k_theta must exceed |e_theta(0)| (barrier constraint |e_theta(0)| < k_theta)"


def invalid_reasons(flat: Mapping[str, np.ndarray], reference="involute") -> np.ndarray:
    """Per lane of flat canonical arrays: '' if valid, else the first rule it breaks (:data:`P.RULES`,
    then :data:`BARRIER_RULE`)."""
    n = len(next(iter(flat.values())))
    reasons = np.full(n, "", dtype=object)
    for rule, mask in P.invalid_reasons(flat).items():
        mask = np.broadcast_to(np.asarray(mask), (n,))
        reasons[(reasons == "") & mask] = rule
    ok = reasons == ""
    e0 = np.full(n, np.nan)
    if ok.any():
        sub = {k: np.asarray(v)[ok] for k, v in flat.items()}
        e0[ok] = pitch_error_of(sub, (int(ok.sum()),), reference)
    reasons[ok & ~(e0 < np.asarray(flat["k_theta"]))] = BARRIER_RULE
    return reasons.astype(str)


def mask_invalid(out: dict, reasons: np.ndarray) -> dict:
    """Metrics of invalid lanes carry no information: floats NaN, booleans False, counts 0, status
    ``invalid_config``; ``invalid_reason`` is added (empty for valid lanes)."""
    bad = np.asarray(reasons) != ""
    res = {}
    for k, v in out.items():
        v = np.array(v)
        if bad.any():
            m = bad.reshape(bad.shape + (1,) * (v.ndim - 1))
            if k == "status":
                v = np.where(bad, STATUS.index("invalid_config"), v).astype(v.dtype)
            elif v.dtype.kind in "fc":
                v = np.where(m, np.nan, v)
            elif v.dtype == bool:
                v = np.where(m, False, v)
            else:
                v = np.where(m, 0, v).astype(v.dtype)
        res[k] = v
    res["invalid_reason"] = np.asarray(reasons).astype(str)
    return res


def trajectory_signals(res: Result) -> dict[str, np.ndarray]:
    """Signals derived from a recorded trajectory: ζ_d, η_d, e_η, η̃ = η_d − η_c and T_d (for
    Figs. 2-3), each of shape batch + (n, 3), and the terms of Lemma 1's ratio, batch + (n,):
    ``h_norm`` = ‖b3(η) − T_d/‖T_d‖‖, ``e_eta_norm`` = ‖e_η‖, ``r_tau_norm`` = ‖r_τ‖ (21) with
    r_τ = η̃̇ + α_τ η̃ (η̇_d exact, by jvp), ``eta_tilde_norm`` = ‖η̃‖; NaN where no sample was taken.

    ``res`` must come from :func:`rollout` with ``record=True``.
    """
    if res.trajectory is None:
        raise ValueError("trajectory_signals needs rollout(..., record=True)")
    cfg = res.config
    p = P.to_params(P.broadcast(P.resolve(res.params)), dtype=jnp.dtype(cfg.dtype))
    ref = cfg.reference
    t = jnp.asarray(res.t, cfg.dtype)
    x = State(*(jnp.asarray(a, cfg.dtype) for a in res.trajectory))

    def one(p, t, x):
        from ..model import dsc, vehicle

        tm = closed_loop.terms(t, x, p, ref)
        eta_tilde = dsc.filter_error(tm.eta_d, x.eta_c)
        eta_d_dot, _ = closed_loop.desired_attitude_rates(t, x, p, ref)
        r_tau = dsc.filter_surface(eta_tilde, eta_d_dot - x.eta_c_dot, p.gains.alpha_tau)
        h = vehicle.b3(tm.trig) - tm.T_d / tm.thrust
        norm = metrics._norm  # the norm the streaming α̂ uses
        return dict(zeta_d=tm.zeta_d, eta_d=tm.eta_d, e_eta=tm.e_eta, eta_tilde=eta_tilde, T_d=tm.T_d,
                    h_norm=norm(h), e_eta_norm=norm(tm.e_eta), r_tau_norm=norm(r_tau), eta_tilde_norm=norm(eta_tilde))

    fn = jax.vmap(one, in_axes=(None, 0, 0))  # over samples
    for _ in res.batch_shape:
        fn = jax.vmap(fn)
    return jax.tree_util.tree_map(np.asarray, jax.jit(fn)(p, t, x))
