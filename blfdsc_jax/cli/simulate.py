"""``blfdsc simulate``: one closed-loop run, a readable summary or one JSON object, Fig. 2/3 plots."""

from __future__ import annotations

import json
import sys

import numpy as np

from ..model import params as P
from .common import UsageError, jsonable, parse_sets, parse_time, reference_arg


def add_parser(sub):
    from ..sim.config import DEFAULT_DT, DEFAULT_HORIZON

    s = sub.add_parser("simulate", help="one closed-loop run: metrics, optional Fig. 2/3 plots")
    s.add_argument("--preset", default="paper", help=f"parameter preset: {', '.join(P.PRESETS)} (default paper)")
    reference_arg(s)
    s.add_argument("--set", action="append", metavar="NAME=VALUE", help="override a parameter (repeatable)")
    s.add_argument("--horizon", default=None, metavar="T", help=f"simulated time in s (default {DEFAULT_HORIZON:g})")
    s.add_argument("--dt", default=None, metavar="DT|auto",
                   help=f"RK4 step in s (default {DEFAULT_DT:g}), or auto: stiffness-controlled, certified")
    s.add_argument("--dt-max", default=None, metavar="S", help="largest step of --dt auto (default 2.5e-4 s)")
    s.add_argument("--dtype", default="float64", choices=("float64", "float32"))
    s.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")
    s.add_argument("--plot", default=None, metavar="DIR", help="write the Fig. 2 and Fig. 3 PNGs into DIR")


def run(args) -> int:
    from ..sim import config as C, rollout as R

    horizon = parse_time("horizon", args.horizon, C.DEFAULT_HORIZON)
    dt = "auto" if args.dt == "auto" else parse_time("dt", args.dt, C.DEFAULT_DT)
    dt_max = parse_time("dt_max", args.dt_max, C.DEFAULT_DT_MAX)
    C.validate_time(horizon, dt, dt_max)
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
    cfg = C.make_config(horizon=horizon, dt=dt, dt_max=dt_max, reference=ref, dtype=args.dtype, record=record)
    if not args.json:
        steps = "stiffness-controlled RK4 steps" if cfg.auto else f"{cfg.n_steps} RK4 steps"
        print(f"simulating {horizon:g} s at {cfg.dt_text} ({steps}, {args.dtype}); compiling on the first run "
              "on this machine (~10 s), loaded from the compilation cache after that", file=sys.stderr, flush=True)
    from ..study.progress import Progress, lane_steps_speed, sim_time_speed

    units = R.progress_units(cfg)
    speed = sim_time_speed(horizon / units) if cfg.auto else lane_steps_speed(cfg.n_steps / units)
    bar = Progress(units, speed, stream=sys.stderr, desc="simulate ", delay=2.0)
    res = R.rollout(values, preset=None, horizon=horizon, dt=dt, dt_max=dt_max, reference=ref, dtype=args.dtype,
                    record=record, progress=lambda done, total: bar.update(done))
    bar.close()
    plots = []
    if record:
        from ..study import figures

        sig = R.trajectory_signals(res)
        plots = figures.simulation_figures(res, sig, args.plot, title=f"{args.preset}, {ref}")
    if args.json:
        print(json.dumps(result_json(res, sets, args, ref, plots)))
    else:
        print(summary_text(res, ref, args.preset, plots))
    return 0


SCALAR_KEYS = ("final_position_error", "rms_position_error", "max_abs_pitch", "max_abs_e_theta", "e_theta0",
               "barrier_ratio", "min_T_zd", "max_norm_T_d", "finite", "t_nonfinite", "filter_escaped",
               "t_filter_escaped", "barrier_breached", "t_barrier_breached")


def result_json(res, sets, args, ref, plots) -> dict:
    from ..model.closed_loop import STATE_NAMES
    from ..sim.config import STATUS

    out = {k: jsonable(res[k]) for k in SCALAR_KEYS}
    for k, v in res.items():
        if k.startswith("final_") and k[6:] in STATE_NAMES or k in out:
            continue
        out[k] = jsonable(v)
    out["status"] = STATUS[int(res["status"])]
    out["final_state"] = {n: jsonable(res[f"final_{n}"]) for n in STATE_NAMES}
    cfg = res.config
    out["config"] = {"preset": args.preset, "reference": ref, "horizon": cfg.horizon,
                     "dt": "auto" if cfg.auto else cfg.step, "dt_max": cfg.dt_max if cfg.auto else cfg.step,
                     "n_steps": int(res["n_steps"]), "dtype": cfg.dtype,
                     "params": {k: jsonable(v) for k, v in res.params.items()}}
    out["plots"] = plots
    return out


def summary_text(res, ref, preset, plots) -> str:
    from ..sim.config import STATUS

    r = {k: np.asarray(v) for k, v in res.items()}
    f = lambda k, fmt=".4g": format(float(r[k]), fmt)  # noqa: E731
    yes = lambda k: "yes" if bool(r[k]) else "NO"  # noqa: E731
    cfg = res.config
    lines = [
        f"BLF-DSC closed loop: preset {preset}, reference {ref}, {cfg.horizon:g} s, {cfg.dt_text}, "
        f"{int(r['n_steps'])} RK4 steps (smallest {float(r['min_dt']):.3g} s), {cfg.dtype}",
        f"  status                        {STATUS[int(r['status'])]}",
        "numerical certificate",
        f"  numerically resolved          {yes('numerically_resolved')}   (RK4 over-amplification {f('rk4_excess', '.2e')}, "
        f"stiffness dt*rho/2.785 = {f('rk4_stiffness_ratio', '.3f')})",
        f"  finite                        {yes('finite')}" + ("" if bool(r["finite"]) else f"   (first non-finite at t = {f('t_nonfinite')} s)"),
        "tracking",
        f"  final |e_zeta|                {f('final_position_error')} m",
        f"  RMS |e_zeta| (last quarter)   {f('rms_position_error')} m",
        "barrier and singularity",
        f"  |e_theta(0)| / k_theta        {f('e_theta0')} / {float(res.params['k_theta']):.4g}",
        f"  max |e_theta| / k_theta       {f('barrier_ratio')}   (blf held: {yes('blf_held')})",
        f"  max |theta|                   {f('max_abs_pitch')} rad  (< pi/2: {yes('pitch_held')})",
        f"  filter (11) escaped           {'yes at t = ' + f('t_filter_escaped') + ' s' if bool(r['filter_escaped']) else 'no'}",
        "measured constants (28)-(34)",
        f"  c = sup|T_d|                  {f('c')} N;  S_x {f('S_x')}, S_y {f('S_y')}, L_z = inf T_zd {f('L_z')} N",
        f"  rho (32), k_theta* (34)       {f('rho')}, {f('k_theta_star')} rad  (k_theta <= k_theta*: {yes('k_theta_ok')})",
        f"  (16) sup|zdd_d| < g           {yes('cond16')};  (17) k_zeta < g - eps: {yes('cond17')}",
        "gain conditions (46)-(48)",
        f"  delta_bar, delta_hat          {f('delta_bar')}, {f('delta_hat')}",
        f"  alpha_hat, beta = alpha c     {f('alpha_hat')}, {f('beta')}",
        f"  k_req (delta_bar / delta_hat) {f('k_req')} / {f('k_req_hat')}   margin k_zeta/k_req {f('conditions_margin')} "
        f"(hold: {yes('conditions_hold')}; binding ({int(r['binding'])}))",
        f"  eps1 = sup|eta_d''|, eps2 = sup|eta_d'|   {f('eps1')}, {f('eps2')};  sup|eta_tilde| {f('filter_error')} rad",
        f"  (19) residual tau2 - alpha_tau tau1 - 1   {f('eq19_residual')}",
    ]
    if plots:
        lines.append("plots: " + ", ".join(plots))
    return "\n".join(lines)


