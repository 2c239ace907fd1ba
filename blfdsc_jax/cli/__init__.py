"""Command line: ``blfdsc simulate``, ``blfdsc sweep``, ``blfdsc plot``.

Bad input ends with one line ``blfdsc: error: ...`` on stderr and exit code 2, no traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any, Sequence

import numpy as np

from . import params as P

EXIT_USAGE = 2


class UsageError(Exception):
    """Bad input from the command line; printed as one line, exit 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage dump
        raise UsageError(message)


def parse_value(name: str, text: str) -> Any:
    """A --set value: a number, ``eq19`` for alpha_tau, or ``a,b,c`` for K_eta / A_eta."""
    text = text.strip()
    if name == "alpha_tau" and text.lower() == P.EQ19:
        return P.EQ19
    parts = [s for s in text.split(",")]
    if len(parts) > 1:
        if name not in P.VECTOR_NAMES:
            raise UsageError(f"--set {name}: takes one number, got {text!r}")
        if len(parts) != 3:
            raise UsageError(f"--set {name}: takes one number or three comma-separated numbers, got {text!r}")
        return [parse_number(name, s) for s in parts]
    return parse_number(name, text)


def parse_number(name: str, text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise UsageError(f"{name} must be a number, got {text!r}") from None
    if not math.isfinite(v):
        raise UsageError(f"{name} must be a finite number, got {text!r}")
    return v


def parse_sets(items: Sequence[str] | None) -> dict[str, Any]:
    out = {}
    for item in items or ():
        if "=" not in item:
            raise UsageError(f"--set takes NAME=VALUE, got {item!r}")
        name, text = item.split("=", 1)
        name = name.strip()
        if name not in P.CANONICAL_NAMES:
            raise UsageError(f"unknown parameter {name!r} in --set; known: {', '.join(P.CANONICAL_NAMES)}")
        out[name] = parse_value(name, text)
    return out


def parse_time(name: str, text: str | None, default: float | None) -> float | None:
    if text is None:
        return default
    v = parse_number(name, text)
    if not v > 0:
        raise UsageError(f"{name} must be > 0, got {text!r}")
    return v


def _jsonable(v):
    a = np.asarray(v)
    if a.dtype == bool:
        return a.tolist()
    if np.issubdtype(a.dtype, np.integer):
        return a.tolist()
    f = a.astype(float)
    if f.ndim == 0:
        x = float(f)
        return x if math.isfinite(x) else None
    return [x if math.isfinite(x) else None for x in f.tolist()]


def _reference_arg(p):
    from .references import REFERENCES

    p.add_argument("--reference", default=None, metavar="NAME",
                   help=f"reference trajectory: {', '.join(REFERENCES)} (default involute)")


def build_parser() -> argparse.ArgumentParser:
    from .runner import DEFAULT_DT, DEFAULT_HORIZON

    parser = _Parser(prog="blfdsc", description="BLF-DSC quadrotor closed loop: simulations and gain-condition sweeps.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    s = sub.add_parser("simulate", help="one closed-loop run: metrics, optional Fig. 2/3 plots")
    s.add_argument("--preset", default="paper", help=f"parameter preset: {', '.join(P.PRESETS)} (default paper)")
    _reference_arg(s)
    s.add_argument("--set", action="append", metavar="NAME=VALUE", help="override a parameter (repeatable)")
    s.add_argument("--horizon", default=None, metavar="T", help=f"simulated time in s (default {DEFAULT_HORIZON:g})")
    s.add_argument("--dt", default=None, metavar="DT|auto",
                   help=f"RK4 step in s (default {DEFAULT_DT:g}), or auto: stiffness-controlled, certified")
    s.add_argument("--dt-max", default=None, metavar="S", help="largest step of --dt auto (default 2.5e-4 s)")
    s.add_argument("--dtype", default="float64", choices=("float64", "float32"))
    s.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")
    s.add_argument("--plot", default=None, metavar="DIR", help="write the Fig. 2 and Fig. 3 PNGs into DIR")

    from . import cli_sweep

    cli_sweep.add_commands(sub)
    return parser


def cmd_simulate(args) -> int:
    from . import runner as R

    horizon = parse_time("horizon", args.horizon, R.DEFAULT_HORIZON)
    dt = "auto" if args.dt == "auto" else parse_time("dt", args.dt, R.DEFAULT_DT)
    dt_max = parse_time("dt_max", args.dt_max, R.DEFAULT_DT_MAX)
    R.validate_time(horizon, dt, dt_max)
    if dt == "auto" and args.plot is not None:
        raise UsageError("--plot needs a fixed --dt (dt auto's sample times differ per lane)")
    ref = args.reference or "involute"
    from .references import get_reference

    try:
        get_reference(ref)
    except ValueError as e:
        raise UsageError(str(e)) from None
    sets = parse_sets(args.set)
    values = P.broadcast(P.resolve(sets, preset=args.preset))
    R.validate_single(values, reference=ref)
    record = args.plot is not None
    if not args.json:
        steps = "stiffness-controlled steps" if dt == "auto" else f"{int(round(horizon / dt))} RK4 steps"
        at = f"dt auto <= {dt_max:g} s" if dt == "auto" else f"dt = {dt:g} s"
        print(f"simulating {horizon:g} s at {at} ({steps}, {args.dtype}); "
              "the first call compiles (10-30 s)...", file=sys.stderr, flush=True)
    res = R.rollout(values, preset=None, horizon=horizon, dt=dt, dt_max=dt_max, reference=ref, dtype=args.dtype,
                    record=record, check_every=40 if record else R.DEFAULT_CHECK_EVERY)
    plots = []
    if record:
        from . import plotting

        sig = R.trajectory_signals(res)
        plots = plotting.simulation_figures(res, sig, args.plot, title=f"{args.preset}, {ref}")
    if args.json:
        print(json.dumps(result_json(res, sets, args, ref, plots)))
    else:
        print(summary_text(res, ref, args.preset, plots))
    return 0


SCALAR_KEYS = ("final_position_error", "rms_position_error", "max_abs_pitch", "max_abs_e_theta", "e_theta0",
               "barrier_ratio", "min_T_zd", "max_norm_T_d", "finite", "t_nonfinite", "filter_escaped",
               "t_filter_escaped", "barrier_breached", "t_barrier_breached")


def result_json(res, sets, args, ref, plots) -> dict:
    from .closed_loop import STATE_NAMES
    from .runner import STATUS

    out = {k: _jsonable(res[k]) for k in SCALAR_KEYS}
    for k, v in res.items():
        if k.startswith("final_") and k[6:] in STATE_NAMES or k in out:
            continue
        out[k] = _jsonable(v)
    out["status"] = STATUS[int(res["status"])]
    out["final_state"] = {n: _jsonable(res[f"final_{n}"]) for n in STATE_NAMES}
    cfg = res.config
    out["config"] = {"preset": args.preset, "reference": ref, "horizon": cfg.horizon,
                     "dt": "auto" if cfg.auto else cfg.step, "dt_max": cfg.dt_max if cfg.auto else cfg.step,
                     "n_steps": int(res["n_steps"]), "dtype": cfg.dtype,
                     "params": {k: _jsonable(v) for k, v in res.params.items()}}
    out["plots"] = plots
    return out


def summary_text(res, ref, preset, plots) -> str:
    from .runner import STATUS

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


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if args.command == "simulate":
            return cmd_simulate(args)
        from . import cli_sweep

        return cli_sweep.dispatch(args)
    except (UsageError, P.ParameterError) as e:
        msg = str(e).splitlines()[0] if str(e) else e.__class__.__name__
        print(f"blfdsc: error: {msg}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("blfdsc: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
