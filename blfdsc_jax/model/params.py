"""Parameters of one closed-loop run: vehicle, controller gains, initial conditions.

Every quantity a user may sweep is an array leaf of a pytree (``typing.NamedTuple``), so the same
structure holds a scalar run or a batch of runs; the batch axis only ever appears through ``vmap``
at the API edge (:mod:`blfdsc_jax.sim.rollout`).

Canonical names (identical in the Python API, the CLI, study files and result datasets):

================  ==========  =====================================================  ===========
paper symbol      name        meaning                                                unit
================  ==========  =====================================================  ===========
m_q               mass        vehicle mass, (1)                                      kg
I_xx, I_yy, I_zz  Ixx ...     principal inertias, I = diag(...), (2)                 kg m^2
k_ζ               k_zeta      position gain, (11)-(12)                               1/s
α_ζ               alpha_zeta  filter gain of (10)                                    1/s
γ_ζ               gamma_zeta  filter gain of (11)                                    1/s
K_η               K_eta       attitude gain (diagonal, 3 values), (26)               N m s
A_η               A_eta       attitude filter gain (diagonal, 3 values), (24)        1/s
τ₁, τ₂            tau1, tau2  DSC filter time constants, (18)                        s^2, s
α_τ               alpha_tau   DSC filter gain, (18); a number or "eq19"              1
k_θ               k_theta     barrier half-width on the pitch error, (27)            rad
θ(0), φ(0), ψ(0)  theta0 ...  initial Euler angles                                   rad
ζ(0)              x0, y0, z0  initial position                                       m
================  ==========  =====================================================  ===========
"""

from __future__ import annotations

import math
from typing import Any, Mapping, NamedTuple

import numpy as np

G = 9.81
"""Gravity (m/s^2), Section 6 / MODEL.md."""


class Vehicle(NamedTuple):
    """Rigid-body constants of (1)-(2)."""

    mass: Any  # () kg
    Ixx: Any  # () kg m^2
    Iyy: Any  # () kg m^2
    Izz: Any  # () kg m^2


class Gains(NamedTuple):
    """Controller gains and filter constants of (10)-(27)."""

    k_zeta: Any  # () position gain k_ζ, (11)-(12)
    alpha_zeta: Any  # () α_ζ, (10)
    gamma_zeta: Any  # () γ_ζ, (11)
    K_eta: Any  # (3,) diagonal of K_η, (26)
    A_eta: Any  # (3,) diagonal of A_η, (24)
    tau1: Any  # () τ₁, (18)
    tau2: Any  # () τ₂, (18)
    alpha_tau: Any  # () α_τ, (18); already resolved if it came from (19)
    k_theta: Any  # () barrier half-width k_θ, (27)


class Initial(NamedTuple):
    """Initial pose; velocities, e_f and η̇_c start at zero, η_c(0) = η_d(0) (MODEL.md)."""

    x0: Any  # () m
    y0: Any  # () m
    z0: Any  # () m
    phi0: Any  # () rad
    theta0: Any  # () rad
    psi0: Any  # () rad


class Params(NamedTuple):
    """All array-valued inputs of one run (or a batch of runs, leaves sharing leading axes)."""

    vehicle: Vehicle
    gains: Gains
    init: Initial


VEHICLE_NAMES = Vehicle._fields
GAIN_NAMES = Gains._fields
INITIAL_NAMES = Initial._fields
VECTOR_NAMES = ("K_eta", "A_eta")
"""Names that hold one value per axis (φ, θ, ψ); a single value applies to all three."""
CANONICAL_NAMES = VEHICLE_NAMES + GAIN_NAMES + INITIAL_NAMES

DEFAULTS: dict[str, Any] = {
    # Section 6 vehicle
    "mass": 0.468,
    "Ixx": 4.856e-3,
    "Iyy": 4.856e-3,
    "Izz": 8.801e-3,
    # Section 6 gains
    "k_zeta": 10.0,
    "alpha_zeta": 1.0,
    "gamma_zeta": 1.0,
    "K_eta": 20.0,
    "A_eta": 50.0,
    "tau1": 1e-4,
    "tau2": 1e-3,
    # Not in the paper (Decision, MODEL.md): (19) cannot hold with the printed τ₁, τ₂ for any
    # α_τ > 0, so the preset assumes α_τ = 1.  k_θ = 1.3 is the barrier width for which the paper
    # example's barrier holds (|e_θ(0)| ≈ 0.58 < 1.3); (34) would give k_θ* ≈ 0.10.
    "alpha_tau": 1.0,
    "k_theta": 1.3,
    # Initial conditions default to zero
    "x0": 0.0,
    "y0": 0.0,
    "z0": 0.0,
    "phi0": 0.0,
    "theta0": 0.0,
    "psi0": 0.0,
}
"""Defaults for every canonical name: the paper's Section 6 values, initial pose zero."""

PRESETS: dict[str, dict[str, Any]] = {
    "paper": {**DEFAULTS, "theta0": 1.2},
    "level": dict(DEFAULTS),
}
"""``paper``: Section 6 exactly (θ(0) = 1.2); ``level``: same gains, starting level (θ(0) = 0)."""

POSITIVE = ("mass", "Ixx", "Iyy", "Izz", "k_zeta", "alpha_zeta", "gamma_zeta", "K_eta", "A_eta",
            "tau1", "tau2", "alpha_tau", "k_theta")
"""Names that must be strictly positive."""

EQ19 = "eq19"
"""The value of ``alpha_tau`` that asks for α_τ = (τ₂ − 1)/τ₁ from (19)."""


class ParameterError(ValueError):
    """A bad parameter value; the message is one line naming the parameter and the rule."""


def alpha_tau_from_eq19(tau1, tau2):
    """(19) τ₂ = α_τ τ₁ + 1  ⇒  α_τ = (τ₂ − 1)/τ₁."""
    return (tau2 - 1.0) / tau1


def eq19_residual(tau1, tau2, alpha_tau):
    """Residual τ₂ − α_τ τ₁ − 1 of (19); zero when the filter poles are −1/τ₁ and −α_τ."""
    return tau2 - alpha_tau * tau1 - 1.0


def _as_number(name: str, value: Any) -> np.ndarray:
    if isinstance(value, bool):
        raise ParameterError(f"{name} must be a number, got {value!r}")
    if isinstance(value, str):
        try:
            return np.asarray(float(value))
        except ValueError:
            raise ParameterError(f"{name} must be a number, got {value!r}") from None
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be a number or an array of numbers, got {value!r}") from None
    return arr


def resolve(values: Mapping[str, Any] | None = None, *, preset: str | None = None) -> dict[str, np.ndarray]:
    """Complete a mapping of canonical names into float arrays, resolving ``alpha_tau="eq19"``.

    Unknown names and non-numeric values raise :class:`ParameterError`.  Vector names
    (``K_eta``, ``A_eta``) get a trailing axis of 3 (one value is repeated on the three axes).
    Nothing is broadcast across names here; :func:`broadcast` does that.
    """
    base = dict(DEFAULTS)
    if preset is not None:
        if preset not in PRESETS:
            raise ParameterError(f"preset must be one of {sorted(PRESETS)}, got {preset!r}")
        base = dict(PRESETS[preset])
    values = dict(values or {})
    for name in values:
        if name not in base:
            raise ParameterError(f"unknown parameter {name!r}; known: {', '.join(CANONICAL_NAMES)}")
    base.update(values)
    eq19 = isinstance(base["alpha_tau"], str) and base["alpha_tau"].strip().lower() == EQ19
    out: dict[str, np.ndarray] = {}
    for name in CANONICAL_NAMES:
        if name == "alpha_tau" and eq19:
            continue
        arr = _as_number(name, base[name])
        if name in VECTOR_NAMES:
            if arr.ndim == 0 or arr.shape[-1] != 3:
                arr = np.repeat(arr[..., None], 3, axis=-1)
        out[name] = arr
    if eq19:
        out["alpha_tau"] = np.asarray(alpha_tau_from_eq19(out["tau1"], out["tau2"]))
    return out


def batch_shape(values: Mapping[str, np.ndarray]) -> tuple[int, ...]:
    """Common batch shape of resolved values (vector names drop their trailing 3)."""
    shapes = [np.shape(v)[:-1] if k in VECTOR_NAMES else np.shape(v) for k, v in values.items()]
    try:
        return tuple(np.broadcast_shapes(*shapes))
    except ValueError:
        raise ParameterError(
            "parameter arrays do not broadcast together: "
            + ", ".join(f"{k}{tuple(s)}" for k, s in zip(values, shapes))
        ) from None


def broadcast(values: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Broadcast resolved values to their common batch shape."""
    shape = batch_shape(values)
    return {k: np.broadcast_to(v, shape + ((3,) if k in VECTOR_NAMES else ())) for k, v in values.items()}


def to_params(values: Mapping[str, Any], dtype=np.float64) -> Params:
    """Build the :class:`Params` pytree from resolved (and broadcast) canonical values."""
    import jax.numpy as jnp

    def leaf(name):
        return jnp.asarray(values[name], dtype=dtype)

    return Params(
        vehicle=Vehicle(*(leaf(n) for n in VEHICLE_NAMES)),
        gains=Gains(*(leaf(n) for n in GAIN_NAMES)),
        init=Initial(*(leaf(n) for n in INITIAL_NAMES)),
    )


def from_params(p: Params) -> dict[str, np.ndarray]:
    """Inverse of :func:`to_params`: canonical name → NumPy array."""
    out = {}
    for group in p:
        for name, value in zip(group._fields, group):
            out[name] = np.asarray(value)
    return out


def make_params(preset: str | None = "paper", dtype=np.float64, **overrides) -> Params:
    """Params for a run: a preset (or the defaults) with keyword overrides, validated.

    >>> p = make_params("paper", k_zeta=5.0)        # doctest: +SKIP
    """
    values = broadcast(resolve(overrides, preset=preset))
    problems = invalid_reasons(values)
    first = _first_problem(problems)
    if first is not None:
        raise ParameterError(first)
    return to_params(values, dtype)


RULES = {
    **{n: "must be > 0" for n in POSITIVE},
    "theta0": "must satisfy |theta0| < pi/2 (Euler singularity)",
}


def invalid_reasons(values: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Per-lane boolean masks of rule violations, keyed by a one-line rule text.

    The pitch-barrier rule |e_θ(0)| < k_θ needs the closed loop's η_d(0) and is checked by
    :func:`blfdsc_jax.sim.rollout.initial_pitch_error`.
    """
    out = {}
    for name in POSITIVE:
        v = np.asarray(values[name])
        bad = ~(v > 0)
        if name in VECTOR_NAMES:
            bad = bad.any(axis=-1)
        if name == "alpha_tau" and np.any(bad):
            out["alpha_tau must be > 0 (derived from (19) as (tau2-1)/tau1 if 'eq19')"] = bad
        else:
            out[f"{name} {RULES[name]}"] = bad
    th = np.asarray(values["theta0"])
    out[f"theta0 {RULES['theta0']}"] = ~(np.abs(th) < math.pi / 2)
    for name in INITIAL_NAMES:
        v = np.asarray(values[name])
        if name != "theta0":
            out[f"{name} must be finite"] = ~np.isfinite(v)
    return out


def _first_problem(problems: Mapping[str, np.ndarray]) -> str | None:
    for rule, mask in problems.items():
        mask = np.asarray(mask)
        if mask.any():
            return rule if mask.ndim == 0 or mask.size == 1 else f"{rule} (in {int(mask.sum())} of {mask.size} runs)"
    return None


def first_problem(values: Mapping[str, np.ndarray]) -> str | None:
    """The first violated rule for resolved values, or None."""
    return _first_problem(invalid_reasons(values))
