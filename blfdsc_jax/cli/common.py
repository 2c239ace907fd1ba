"""What every command shares: one-line usage errors, value parsing, JSON conversion.

Bad input ends with one line ``blfdsc: error: ...`` on stderr and exit code 2, no traceback.
"""

from __future__ import annotations

import argparse
import math
from typing import Any, Sequence

import numpy as np

from ..model import params as P

EXIT_USAGE = 2


class UsageError(Exception):
    """Bad input from the command line; printed as one line, exit 2."""


class _Parser(argparse.ArgumentParser):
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
        if len(parts) != 3:
            raise UsageError(f"--set {name}: takes one number or three comma-separated numbers, got {text!r}")
        return P.per_axis(*(parse_number(name, s) for s in parts))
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


