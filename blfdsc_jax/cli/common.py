"""What every command shares: one-line usage errors, value parsing, JSON conversion.

Bad input ends with one line ``blfdsc: error: ...`` on stderr and exit code 2, no traceback.
"""

from __future__ import annotations

import argparse
import math
import re
from typing import Any, Sequence

import numpy as np

from ..model import params as P

EXIT_USAGE = 2


class UsageError(Exception):
    """Bad input from the command line; printed as one line, exit 2."""


NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-(inf|infinity|nan)$", re.IGNORECASE)
"""What argparse must read as an option's value, not as an option: a negative number in any notation
float() takes (``-1e-5``, ``-.5``, ``-inf``), so ``--rtol -1e-5`` reaches the option's own rule.
argparse's own pattern (before Python 3.13) knows only ``-1`` and ``-1.5``; no option of this CLI looks
like a negative number, which is what lets argparse take such words for values."""


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = NEGATIVE_NUMBER  # argparse's hook for "looks like a negative number"

    def error(self, message):  # one line, no usage dump
        raise UsageError(message)


def parse_value(name: str, text: str) -> Any:
    """A --set value: a number, ``eq19`` for alpha_tau, or ``a,b,c`` for K_eta / A_eta: the three
    Euler axes φ, θ, ψ (a :class:`~blfdsc_jax.model.params.per_axis`; one lane, never three)."""
    text = text.strip()
    if name == "alpha_tau" and text.lower() == P.EQ19:
        return P.EQ19
    parts = [s for s in text.split(",")]
    if len(parts) > 1:
        if name not in P.VECTOR_NAMES:
            raise UsageError(f"--set {name}: takes one number, got {text!r}")
        rule = (f"--set {name}: takes one number or three comma-separated numbers (the phi, theta, psi axes, e.g. "
                f"--set {name}=15,20,25), got {text!r}")
        if len(parts) != 3:
            raise UsageError(rule)
        try:
            values = [float(s) for s in parts]
        except ValueError:  # '[1,2,3]': the whole value in the message, not its first piece
            raise UsageError(rule) from None
        if not all(math.isfinite(v) for v in values):
            raise UsageError(f"--set {name}: each of the three axes must be a finite number, got {text!r}")
        return P.per_axis(*values)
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


def make_out_dir(path: str, option: str = "--out") -> None:
    """Create an output directory (and its parents) before anything runs, so that one that cannot
    be made or written is one line naming ``option`` (``--out: cannot create directory '/proc/x':
    No such file or directory``), with nothing left behind, not a traceback after the work."""
    from ..study.outdir import OutDirError, make_dir

    try:
        make_dir(path)
    except OutDirError as e:
        raise UsageError(f"{option}: {e}") from None


def jsonable(v):
    """A metric or parameter as JSON: booleans, integers and strings as they are, floats with the
    non-finite ones (e.g. "never" times) as ``null``."""
    a = np.asarray(v)
    if a.dtype == bool or a.dtype.kind in "iuUS":
        return a.tolist()
    f = a.astype(float)
    if f.ndim == 0:
        x = float(f)
        return x if math.isfinite(x) else None
    return [x if math.isfinite(x) else None for x in f.tolist()]


def reference_arg(p):
    from ..model.references import REFERENCES

    p.add_argument("--reference", default=None, metavar="NAME",
                   help=f"reference trajectory: {', '.join(REFERENCES)} (default involute)")




def step_args(p, defaults_from: str = "the scheme's") -> None:
    """The integration options every simulating command shares: scheme, step, tolerances, samples."""
    from ..sim.config import (DEFAULT_DT, DEFAULT_DT_MAX, DEFAULT_SAMPLE_DT, SCHEMES, STIFF_ALIAS, STIFF_ATOL,
                              STIFF_DT_MAX, STIFF_RTOL)

    p.add_argument("--scheme", default=None, metavar="NAME",
                   help=f"integration scheme: rk4 (classical RK4) or stiff (= {STIFF_ALIAS}, an L-stable "
                        f"Rosenbrock method; also {', '.join(s for s in SCHEMES if s != 'rk4')}; default: {defaults_from})")
    p.add_argument("--dt", default=None, metavar="DT|auto",
                   help=f"step in s, or auto: rk4's stiffness-controlled step (rk4 default {DEFAULT_DT:g}) or the stiff "
                        "scheme's adaptive steps (its default); fixed steps are rounded down to whole steps per horizon")
    p.add_argument("--dt-max", default=None, metavar="S",
                   help=f"largest step with --dt auto, only with it (default {DEFAULT_DT_MAX:g} s for rk4, "
                        f"{STIFF_DT_MAX:g} s stiff)")
    p.add_argument("--rtol", default=None, metavar="R",
                   help=f"stiff scheme only: relative tolerance of its adaptive steps, which also certifies its "
                        f"fixed ones (default {STIFF_RTOL:g})")
    p.add_argument("--atol", default=None, metavar="A",
                   help=f"stiff scheme only: absolute tolerance (default {STIFF_ATOL:g})")
    p.add_argument("--sample-dt", default=None, metavar="S",
                   help=f"stiff scheme only: seconds between the metric samples taken from its dense output "
                        f"(default {DEFAULT_SAMPLE_DT:g})")


def step_options(args) -> dict[str, Any]:
    """The options of :func:`step_args` that were given, parsed (absent ones left out)."""
    out = {}
    if args.scheme is not None:
        out["scheme"] = args.scheme.strip()
    if args.dt is not None:
        out["dt"] = "auto" if args.dt.strip() == "auto" else parse_time("dt", args.dt, None)
    for name in ("dt_max", "rtol", "atol", "sample_dt"):
        text = getattr(args, name)
        if text is not None:
            out[name] = parse_time(name, text, None)
    return out
