"""``blfdsc simulate``: one closed-loop run, a readable summary or one JSON object, Fig. 2/3 plots."""

from __future__ import annotations

import json
import sys

import numpy as np

from ..model import params as P
from .common import UsageError, jsonable, parse_sets, parse_time, reference_arg, step_args, step_options


def add_parser(sub):
    from ..sim.config import DEFAULT_HORIZON

    s = sub.add_parser("simulate", help="one closed-loop run: metrics, optional Fig. 2/3 plots")
    s.add_argument("--preset", default="paper", help=f"parameter preset: {', '.join(P.PRESETS)} (default paper)")
    reference_arg(s)
    s.add_argument("--set", action="append", metavar="NAME=VALUE",
                   help="override a parameter (repeatable; blfdsc list params; K_eta=a,b,c sets the three axes)")
    s.add_argument("--horizon", default=None, metavar="T", help=f"simulated time in s (default {DEFAULT_HORIZON:g})")
    step_args(s, "stiff, adaptive; --scheme rk4 is fixed-step RK4 at 2.5e-5 s, the API's default")
    s.add_argument("--dtype", default="float64", choices=("float64", "float32"),
                   help="floating-point precision (default float64; float32 is an opt-in, see the docs: Schemes, Precision)")
    s.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")
    s.add_argument("--plot", default=None, metavar="DIR", help="write the Fig. 2 and Fig. 3 PNGs into DIR")
    s.add_argument("--record-every", default=None, metavar="S",
                   help="with --plot: seconds between plotted samples, > 0 and <= horizon (default: horizon/1000)")
    s.add_argument("--sensitivity", action="append", metavar="NAME",
                   help="also print d(metric)/d(NAME) of the smooth metrics, by forward-mode jvp through the "
                        "run (repeatable; K_eta/A_eta move the three axes together; not with --plot)")


DEFAULT_SCHEME = "stiff"
"""simulate's scheme unless --scheme is given: the stiff scheme's adaptive steps, chosen by measurement
(README, "Command line": the paper case in 1,663 steps, 3.6-4.1 s warm, against 400,000 fixed RK4
steps and 3.2x that time, or RK4 dt auto's 5.7 s with constants it cannot locate).  ``--scheme rk4``
is fixed-step RK4 at 2.5e-5 s, the default of the API (:func:`blfdsc_jax.rollout`) and of study files."""


def run(args) -> int:
    from ..sim import config as C, rollout as R

    horizon = parse_time("horizon", args.horizon, C.DEFAULT_HORIZON)
    steps = {"scheme": DEFAULT_SCHEME, **step_options(args)}
    record_every = parse_time("record_every", args.record_every, None)
    if record_every is not None and args.plot is None:
        raise UsageError("record_every sets the sampling of the --plot figures: give --plot DIR with it")
    ref = args.reference or "involute"
    from ..model.references import get_reference

    try:
        get_reference(ref)
    except ValueError as e:
        raise UsageError(str(e)) from None
    sets = parse_sets(args.set)
    values = P.broadcast(P.resolve(sets, preset=args.preset))
    R.validate_single(values, reference=ref)
    record = args.plot is not None
    sens = ()
    if args.sensitivity:
        from ..sim.sensitivity import check_names

        if record:
            raise UsageError("sensitivity: not with --plot (one traced run computes the derivatives; plot separately)")
        try:
            sens = check_names(args.sensitivity)
        except P.ParameterError as e:
            raise UsageError(str(e)) from None
    cfg = C.make_config(horizon=horizon, reference=ref, dtype=args.dtype, record=record, record_every=record_every,
                        **steps)
    plot_dirs = plot_dir(args.plot) if record else []  # before anything runs or is printed
    if not args.json:
        n = ("adaptive steps" if cfg.stiff else "stiffness-controlled RK4 steps") if cfg.auto else \
            f"{cfg.n_steps} {'steps' if cfg.stiff else 'RK4 steps'}"
        print(f"simulating {horizon:g} s at {cfg.dt_text} ({n}, {args.dtype})", file=sys.stderr, flush=True)
    from ..cache import compile_notice
    from ..study.progress import Progress, lane_steps_speed, sim_time_speed

    units = R.progress_units(cfg)
    speed = sim_time_speed(horizon / units) if cfg.auto or cfg.stiff else lane_steps_speed(cfg.n_steps / units)
    bar = Progress(units, speed, stream=sys.stderr, desc="simulate ", delay=2.0)
    say = (lambda: None) if args.json else (lambda: bar.write(COMPILE_NOTICE))
    try:
        with compile_notice(say):
            if sens:
                if not args.json:
                    print(f"sensitivities: one traced run per direction ({', '.join(sens)}), compiled once; no "
                          "progress bar", file=sys.stderr, flush=True)
                res = R.rollout(values, preset=None, horizon=horizon, reference=ref, dtype=args.dtype,
                                sensitivities=sens, **steps)
            else:
                res = R.rollout(values, preset=None, horizon=horizon, reference=ref, dtype=args.dtype, record=record,
                                record_every=record_every, progress=lambda done, total: bar.update(done), **steps)
    except BaseException:
        remove_dirs(plot_dirs)  # nothing half-made left behind
        raise
    bar.close()
    changed = changed_parameters(res.params, args.preset)
    plots = []
    if record:
        from ..study import figures

        sig = R.trajectory_signals(res)
        event = first_event(res)
        try:
            plots = figures.simulation_figures(res, sig, args.plot, title=run_label(args.preset, ref, changed),
                                               event=None if event is None else event[1:])
        except OSError as e:
            raise UsageError(f"--plot: cannot write the figures into {args.plot!r}: {e.strerror or e}") from None
    if args.json:
        out = result_json(res, changed, args, ref, plots)
        if sens:
            out["sensitivities"] = sensitivities_json(res, sens)
        print(json.dumps(out))
    else:
        print(summary_text(res, ref, args.preset, changed, plots))
        if sens:
            print(sensitivities_text(res, sens))
    return 0


COMPILE_NOTICE = ("compiling the run's program, the first time on this machine (~10-40 s, or waiting for another "
                  "process compiling it); later runs load it from the compilation cache")
"""Said when a compile is actually running (:func:`blfdsc_jax.cache.compile_notice`), not on every run."""


def plot_dir(path: str) -> list[str]:
    """Make the --plot folder (and its parents) before the run, so that one that cannot be made or
    written is one line naming --plot, not a traceback after the run; returns the folders made."""
    from ..study.outdir import OutDirError, make_dir

    try:
        return make_dir(path)
    except OutDirError as e:
        raise UsageError(f"--plot: {e}") from None


def remove_dirs(made) -> None:
    """Remove the (still empty) folders :func:`plot_dir` made, innermost first."""
    import contextlib
    import os

    for d in reversed(made):
        with contextlib.suppress(OSError):
            os.rmdir(d)


SENSITIVITY_SHOWN = ("final_position_error", "rms_position_error", "barrier_ratio", "max_abs_pitch", "filter_error",
                     "c", "k_theta_star", "delta_hat")
"""The metrics whose derivatives the text summary shows (--json has every smooth metric)."""


def sensitivities_json(res, names) -> dict:
    from ..sim.sensitivity import SMOOTH

    return {n: {m: jsonable(res[f"d_{m}_d_{n}"]) for m in SMOOTH if f"d_{m}_d_{n}" in res} for n in names}


def sensitivities_text(res, names) -> str:
    lines = ["sensitivities d(metric)/d(parameter), steps held (forward-mode jvp; --json for every smooth metric)",
             "  " + f"{'metric':<22}" + "".join(f"{n:>14}" for n in names)]
    for m in SENSITIVITY_SHOWN:
        lines.append("  " + f"{m:<22}" + "".join(f"{float(res[f'd_{m}_d_{n}']):>14.4g}" for n in names))
    return "\n".join(lines)


def changed_parameters(values, preset: str) -> dict[str, np.ndarray]:
    """The resolved parameters of a run that differ from its preset's (canonical name → value)."""
    base = P.resolve(None, preset=preset)
    return {k: np.asarray(v) for k, v in values.items() if not np.array_equal(np.asarray(v), base[k])}


def _value_text(v) -> str:
    a = np.asarray(v, dtype=float)
    if a.ndim and np.all(a == a.flat[0]):  # K_eta/A_eta equal on the three axes
        a = a.flat[0]
    return f"{float(a):.6g}" if np.ndim(a) == 0 else "(" + ", ".join(f"{x:.6g}" for x in a) + ")"


def parameters_text(changed: dict) -> str:
    """``k_zeta = 5, K_eta = (15, 20, 25)``, or ``''`` when nothing differs from the preset."""
    return ", ".join(f"{k} = {_value_text(v)}" for k, v in changed.items())


def run_label(preset: str, ref: str, changed: dict) -> str:
    """What was run, in a few words: the preset with every override, and the reference."""
    over = parameters_text(changed)
    return f"preset {preset}{' with ' + over if over else ''}, reference {ref}"


EVENTS = (("t_filter_escaped", "filter_escaped", "filter (11) escaped"),
          ("t_barrier_breached", "barrier_breached", "barrier breached (|e_theta| reached k_theta)"),
          ("t_nonfinite", "nonfinite", "state turned non-finite"))
"""The events that end a run (its metrics freeze there): time metric, name, text.  At equal times the
earlier entry counts (an escape detected at the blow-up step itself is the escape)."""


def first_event(res) -> tuple[str, str, float] | None:
    """The run's first event as (name, text, time), from its event times (∞ = never); None if none."""
    times = [(float(res[key]), i) for i, (key, _, _) in enumerate(EVENTS)]
    t, i = min(times)
    return (EVENTS[i][1], EVENTS[i][2], t) if np.isfinite(t) else None


RUN_VERDICTS = ("blf_held", "pitch_held", "filter_escaped", "barrier_breached")
"""The controller's yes/no of a run: unknown when the run is numerically unresolved (its numbers are the
integration's doing)."""
CONSTANT_VERDICTS = ("k_theta_ok", "cond16", "cond17", "conditions_hold", "conditions_hold_hat")
"""The yes/no read from the measured constants: unknown also when they were not located to tolerance."""


def unknown_verdicts(res) -> tuple[str, ...]:
    """The verdicts of ``res`` that cannot be read from it (:data:`RUN_VERDICTS` of an unresolved run,
    :data:`CONSTANT_VERDICTS` of an unresolved run or of constants not located)."""
    run = unresolved(res)
    located = bool(np.asarray(res["constants_converged"]))
    return (RUN_VERDICTS if run else ()) + (CONSTANT_VERDICTS if run or not located else ())


SCALAR_KEYS = ("final_position_error", "rms_position_error", "max_abs_pitch", "max_abs_e_theta", "e_theta0",
               "barrier_ratio", "min_T_zd", "max_norm_T_d", "finite", "t_nonfinite", "filter_escaped",
               "t_filter_escaped", "barrier_breached", "t_barrier_breached")


def result_json(res, changed, args, ref, plots) -> dict:
    from ..model.closed_loop import STATE_NAMES
    from ..sim.config import STATUS

    out = {k: jsonable(res[k]) for k in SCALAR_KEYS}
    for k, v in res.items():
        if k.startswith("final_") and k[6:] in STATE_NAMES or k in out:
            continue
        out[k] = jsonable(v)
    unknown = unknown_verdicts(res)
    for k in unknown:  # a verdict the run cannot give is null, never a raw true/false
        out[k] = None
    out["unknown_verdicts"] = list(unknown)
    out["status"] = STATUS[int(res["status"])]
    out["final_state"] = {n: jsonable(res[f"final_{n}"]) for n in STATE_NAMES}
    event = first_event(res)
    out["first_event"] = None if event is None else {"event": event[0], "t": event[2]}
    cfg = res.config
    out["config"] = {"preset": args.preset, "reference": ref, "horizon": cfg.horizon, "scheme": cfg.scheme,
                     "dt": "auto" if cfg.auto else cfg.step, "dt_max": cfg.dt_max if cfg.auto else cfg.step,
                     "n_steps": int(res["n_steps"]), "dtype": cfg.dtype,
                     **({"rtol": cfg.rtol, "atol": cfg.atol, "sample_dt": cfg.sample_dt} if cfg.stiff else {}),
                     "params": {k: jsonable(v) for k, v in res.params.items()},
                     "changed": {k: jsonable(v) for k, v in changed.items()}}
    if plots:
        out["config"]["record_every"] = cfg.record_spacing
    out["plots"] = plots
    return out


UNRESOLVED_EVENTS = {"filter_escaped": "|e_f| reached the escape threshold",
                     "barrier_breached": "|e_theta| reached k_theta", "nonfinite": "the state turned non-finite"}
"""What an event of a numerically unresolved run is: something the numbers did, not a controller event."""


def unresolved(res) -> bool:
    """Whether the run's steps were not certified: then no controller verdict can be read from it."""
    from ..sim.config import STATUS

    return STATUS[int(res["status"])] == "numerically_unresolved"


def ending_text(res) -> tuple[str, str]:
    """(how the run ended, the qualifier of every metric): at the horizon, or at its first event
    (or a stall of dt = "auto"), where the library froze every metric and the final state.  The event
    of a numerically unresolved run is said as what the numbers did, not as a controller event."""
    t_end = float(res["t_end"])
    event = first_event(res)
    if event is not None and unresolved(res):
        name, _, t = event
        return (f"at t = {t:.4g} s, where {UNRESOLVED_EVENTS[name]} in a numerically unresolved run (not a verdict "
                f"on the controller); every metric below is up to then (final state at t = {t_end:.4g} s)",
                f" up to t = {t:.4g} s")
    if event is not None:
        _, what, t = event
    elif bool(res["stalled"]):
        what = ("the stiff scheme needed a step below its floor" if res.config.stiff
                else "dt auto stalled (needed a step below dt_max/1000)")
        t = t_end
    else:
        return f"at the horizon, t = {t_end:.4g} s", ""
    return (f"{what} at t = {t:.4g} s; every metric below is up to then (final state at t = {t_end:.4g} s)",
            f" up to t = {t:.4g} s")


def summary_text(res, ref, preset, changed, plots) -> str:
    from ..sim.config import STATUS

    r = {k: np.asarray(v) for k, v in res.items()}
    f = lambda k, fmt=".4g": format(float(r[k]), fmt)  # noqa: E731
    yes = lambda k: "yes" if bool(r[k]) else "NO"  # noqa: E731  (the certificate's own answers)
    unknown = unresolved(res)
    hidden = unknown_verdicts(res)  # no verdict from unresolved numbers, nor from constants not located

    def verdict(k):
        if k not in hidden:
            return yes(k)
        return "unknown" if unknown else "unknown (constants not located)"

    cfg = res.config
    ended, upto = ending_text(res)
    over = parameters_text(changed)
    escaped = ("unknown" if unknown else
               "yes at t = " + f('t_filter_escaped') + " s" if bool(r['filter_escaped']) else "no")
    lines = [
        f"BLF-DSC closed loop: {run_label(preset, ref, changed)}",
        f"  settings                      reference {ref}, horizon {cfg.horizon:g} s, {cfg.dt_text}, "
        f"{int(r['n_steps'])} {'steps' if cfg.stiff else 'RK4 steps'} (smallest {float(r['min_dt']):.3g} s"
        + (f", {int(r['n_rejected'])} rejected" if cfg.stiff else "") + f"), {cfg.dtype}",
        f"  parameters                    {over + ' (the others' if over else 'all'} as preset {preset}"
        + (")" if over else ""),
        f"  status                        {STATUS[int(r['status'])]}",
        *(["  verdicts                      unknown: the run is numerically unresolved (the certificate below), so "
           "its events, bounds and conditions are the integration's doing, not the controller's"] if unknown else []),
        f"  run ended                     {ended}",
        "numerical certificate",
        f"  numerically resolved          {yes('numerically_resolved')}   "
        + (f"(largest error estimate of an accepted step {f('err_max', '.3f')} of the tolerance; L-stable scheme: "
           "no stability bound on the step)" if cfg.stiff else
           f"(RK4 over-amplification {f('rk4_excess', '.2e')}, stiffness dt*rho/2.785 = {f('rk4_stiffness_ratio', '.3f')})"),
        f"  finite                        {yes('finite')}" + ("" if bool(r["finite"]) else f"   (first non-finite at t = {f('t_nonfinite')} s)"),
        f"  constants located             {yes('constants_converged')}   (largest error estimate {f('locate_gap', '.2g')} "
        f"of 1e-4" + (f"; ratios' (atol+rtol)/denominator {f('ratio_int_error', '.2g')} of 1e-3; "
                      f"{int(r['refine_evals'])} refinement evaluations" if cfg.stiff else "")
        + f"; located values moved up to {f('refine_moved', '.2g')} from the samples)",
        "tracking",
        f"  final |e_zeta|                {f('final_position_error')} m   (at t = {f('t_end')} s)",
        "  RMS |e_zeta| (last quarter)   " + (f"{f('rms_position_error')} m" if np.isfinite(r["rms_position_error"])
                                                 else "n/a (the run ended before the last quarter of the horizon)"),
        "barrier and singularity" + upto,
        f"  |e_theta(0)| / k_theta        {f('e_theta0')} / {float(res.params['k_theta']):.4g}",
        f"  max |e_theta| / k_theta       {f('barrier_ratio')}   (blf held{upto}: {verdict('blf_held')})",
        f"  max |theta|                   {f('max_abs_pitch')} rad  (< pi/2{upto}: {verdict('pitch_held')})",
        f"  filter (11) escaped           {escaped}",
        "measured constants (28)-(34)" + upto,
        f"  c = sup|T_d|                  {f('c')} N;  S_x {f('S_x')}, S_y {f('S_y')}, L_z = inf T_zd {f('L_z')} N",
        f"  rho (32), k_theta* (34)       {f('rho')}, {f('k_theta_star')} rad  "
        f"(k_theta <= k_theta*: {verdict('k_theta_ok')})",
        f"  (16) sup|zdd_d| < g           {verdict('cond16')};  (17) k_zeta < g - eps: {verdict('cond17')}",
        "gain conditions (46)-(48)" + upto,
        f"  delta_bar, delta_hat          {f('delta_bar')}, {f('delta_hat')}",
        f"  alpha_hat, beta = alpha c     {f('alpha_hat')}, {f('beta')}",
        f"  k_req (delta_bar / delta_hat) {f('k_req')} / {f('k_req_hat')}   margin k_zeta/k_req {f('conditions_margin')} "
        f"(hold: {verdict('conditions_hold')}; binding ({int(r['binding'])}))",
        f"  eps1 = sup|eta_d''|, eps2 = sup|eta_d'|   {f('eps1')}, {f('eps2')};  sup|eta_tilde| {f('filter_error')} rad",
        f"  (19) residual tau2 - alpha_tau tau1 - 1   {f('eq19_residual')}",
    ]
    if plots:
        lines.append("plots: " + ", ".join(plots))
    return "\n".join(lines)
