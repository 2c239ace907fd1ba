"""Parameters of one closed-loop run: vehicle, controller gains, initial conditions.

Every quantity a user may sweep is an array leaf of a pytree (``typing.NamedTuple``), so the same
structure holds a scalar run or a batch of runs; the batch axis only ever appears through ``vmap``
at the API edge (:mod:`blfdsc_jax.sim.rollout`).

Canonical names (identical in the Python API, the CLI, study files and result datasets), with
their paper symbol, meaning and unit in :data:`INFO` (``blfdsc list params`` prints it), their
Section 6 values in :data:`DEFAULTS` and their rules in :data:`RULES`.

Lanes and axes.  In the API every plain value (scalar, list, NumPy array) is a value per *lane*:
arrays of all names broadcast together into the batch shape.  ``K_eta`` and ``A_eta`` are
diagonal matrices (one value per Euler axis φ, θ, ψ): a plain value applies to all three axes,
and :class:`per_axis` gives the three axes different values (each of them may itself be an array
of lanes).  A trailing axis of 3 is never read as the three Euler axes, except in resolve's own
output form (:func:`resolve`).  On the command line (``--set K_eta=15,20,25``) three
comma-separated numbers mean the three axes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, NamedTuple

import numpy as np

G = 9.81
"""Gravity (m/s^2), Section 6."""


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
    """Initial pose and rates: ζ(0), η(0), ζ̇(0), η̇(0) (the rates default to rest); e_f and η̇_c
    start at zero, η_c(0) = η_d(0) (docs/paper/errata.md, 3)."""

    x0: Any  # () m
    y0: Any  # () m
    z0: Any  # () m
    phi0: Any  # () rad
    theta0: Any  # () rad
    psi0: Any  # () rad
    xdot0: Any  # () m/s, inertial frame
    ydot0: Any  # () m/s
    zdot0: Any  # () m/s
    phidot0: Any  # () rad/s, Euler rates (not body rates)
    thetadot0: Any  # () rad/s
    psidot0: Any  # () rad/s


class Plant(NamedTuple):
    """The plant the controller flies, where it differs from the controller's model (robustness).

    The controller (10)-(27) always uses the nominal :class:`Vehicle`; the equations of motion use
    these: m_p ζ̈ = b3(η) T − m_p g e_z + F and I_p ω̇ + ω × I_p ω = τ + τ_d, with a constant force
    F (inertial frame) and torque τ_d (body frame).  The plant values default to the nominal ones.
    """

    plant_mass: Any  # () kg
    plant_Ixx: Any  # () kg m^2
    plant_Iyy: Any  # () kg m^2
    plant_Izz: Any  # () kg m^2
    force_x: Any  # () N, inertial frame
    force_y: Any  # () N
    force_z: Any  # () N
    torque_x: Any  # () N m, body frame
    torque_y: Any  # () N m
    torque_z: Any  # () N m


class Params(NamedTuple):
    """All array-valued inputs of one run (or a batch of runs, leaves sharing leading axes)."""

    vehicle: Vehicle
    gains: Gains
    init: Initial
    plant: Plant


VEHICLE_NAMES = Vehicle._fields
GAIN_NAMES = Gains._fields
INITIAL_NAMES = Initial._fields
PLANT_NAMES = Plant._fields
NOMINAL_OF = {"plant_mass": "mass", "plant_Ixx": "Ixx", "plant_Iyy": "Iyy", "plant_Izz": "Izz"}
"""A plant value left unset (None) takes the controller's nominal value of this name."""
DISTURBANCE_NAMES = ("force_x", "force_y", "force_z", "torque_x", "torque_y", "torque_z")
VECTOR_NAMES = ("K_eta", "A_eta")
"""Diagonal gains, one value per Euler axis (φ, θ, ψ): a plain value applies to all three,
:class:`per_axis` sets them one by one."""
CANONICAL_NAMES = VEHICLE_NAMES + GAIN_NAMES + INITIAL_NAMES + PLANT_NAMES

INFO: dict[str, tuple[str, str, str]] = {
    "mass": ("m_q", "vehicle mass, (1)", "kg"),
    "Ixx": ("I_xx", "principal inertia about body x, I = diag(...), (2)", "kg m^2"),
    "Iyy": ("I_yy", "principal inertia about body y, (2)", "kg m^2"),
    "Izz": ("I_zz", "principal inertia about body z, (2)", "kg m^2"),
    "k_zeta": ("k_ζ", "position gain, (11)-(12)", "1/s"),
    "alpha_zeta": ("α_ζ", "gain of tanh(e_ζ) in r_ζ, (10)", "1/s"),
    "gamma_zeta": ("γ_ζ", "damping of the auxiliary filter, (11)", "1/s"),
    "K_eta": ("K_η", "attitude gain, diagonal, (26)", "N m s"),
    "A_eta": ("A_η", "attitude error gain in r_η, diagonal, (24)", "1/s"),
    "tau1": ("τ₁", "DSC filter constant of η̈_c, (18)", "s^2"),
    "tau2": ("τ₂", "DSC filter constant of η̇_c, (18)", "s"),
    "alpha_tau": ("α_τ", 'DSC filter gain, (18); a number or "eq19": (τ₂ − 1)/τ₁ from (19)', "1"),
    "k_theta": ("k_θ", "barrier half-width on the pitch error e_θ, (27)", "rad"),
    "x0": ("x(0)", "initial position ζ(0), x", "m"),
    "y0": ("y(0)", "initial position ζ(0), y", "m"),
    "z0": ("z(0)", "initial position ζ(0), z (up)", "m"),
    "phi0": ("φ(0)", "initial roll", "rad"),
    "theta0": ("θ(0)", "initial pitch", "rad"),
    "psi0": ("ψ(0)", "initial yaw", "rad"),
    "xdot0": ("ẋ(0)", "initial velocity ζ̇(0), x (inertial frame)", "m/s"),
    "ydot0": ("ẏ(0)", "initial velocity ζ̇(0), y", "m/s"),
    "zdot0": ("ż(0)", "initial velocity ζ̇(0), z (up)", "m/s"),
    "phidot0": ("φ̇(0)", "initial roll rate (Euler rate, η̇(0))", "rad/s"),
    "thetadot0": ("θ̇(0)", "initial pitch rate (Euler rate)", "rad/s"),
    "psidot0": ("ψ̇(0)", "initial yaw rate (Euler rate)", "rad/s"),
    "plant_mass": ("m_p", "the plant's mass (default: mass; the controller keeps using mass)", "kg"),
    "plant_Ixx": ("I_p,xx", "the plant's inertia about body x (default: Ixx)", "kg m^2"),
    "plant_Iyy": ("I_p,yy", "the plant's inertia about body y (default: Iyy)", "kg m^2"),
    "plant_Izz": ("I_p,zz", "the plant's inertia about body z (default: Izz)", "kg m^2"),
    "force_x": ("F_x", "constant disturbance force, inertial x, added to (1)", "N"),
    "force_y": ("F_y", "constant disturbance force, inertial y", "N"),
    "force_z": ("F_z", "constant disturbance force, inertial z (up)", "N"),
    "torque_x": ("τ_d,x", "constant disturbance torque, body x, added to τ in (2)", "N m"),
    "torque_y": ("τ_d,y", "constant disturbance torque, body y", "N m"),
    "torque_z": ("τ_d,z", "constant disturbance torque, body z", "N m"),
}
"""Canonical name → (paper symbol, meaning with its equation, unit)."""


@dataclass(frozen=True, eq=False)
class per_axis:
    """One value per Euler axis (φ, θ, ψ) of a diagonal gain, ``K_eta`` (26) or ``A_eta`` (24).

    ``bj.rollout({"A_eta": bj.per_axis(10.0, 50.0, 200.0)})`` is one lane with A_η =
    diag(10, 50, 200); ``{"A_eta": np.array([10.0, 50.0, 200.0])}`` is three lanes, each with one
    value on all three axes.  Each component may be an array of lanes (they broadcast together).
    NumPy reads a ``per_axis`` as its values stacked on a trailing axis of 3 (``np.asarray``).
    """

    phi: Any
    theta: Any
    psi: Any

    def stacked(self, name: str = "per_axis") -> np.ndarray:
        """The three components broadcast together and stacked: shape lanes + (3,)."""
        parts = [_as_number(f"{name} ({axis})", v) for axis, v in zip(("phi", "theta", "psi"), self.components)]
        try:
            return np.stack(np.broadcast_arrays(*parts), axis=-1)
        except ValueError:
            raise ParameterError(f"{name}: the per_axis components do not broadcast together, shapes "
                                 + ", ".join(str(np.shape(p)) for p in parts)) from None

    @property
    def components(self) -> tuple:
        return (self.phi, self.theta, self.psi)

    def __array__(self, dtype=None, copy=None):
        a = self.stacked()
        return a if dtype is None else a.astype(dtype)

    def __repr__(self):
        def show(v):
            a = np.asarray(v)
            return repr(float(a)) if a.ndim == 0 and a.dtype.kind in "iuf" else repr(v)
        return "per_axis(" + ", ".join(show(v) for v in self.components) + ")"

    @classmethod
    def of(cls, values) -> "per_axis":
        """From an array whose trailing axis holds (φ, θ, ψ), shape lanes + (3,)."""
        a = np.asarray(values)
        if a.ndim == 0 or a.shape[-1] != 3:
            raise ParameterError(f"per_axis.of needs a trailing axis of 3, got shape {a.shape}")
        return cls(a[..., 0], a[..., 1], a[..., 2])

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
    # Not in the paper (docs/paper/errata.md, 4-5): (19) cannot hold with the printed τ₁, τ₂ for any
    # α_τ > 0, so the preset assumes α_τ = 1.  k_θ = 1.3 is the barrier width for which the paper
    # example's barrier holds (|e_θ(0)| ≈ 0.58 < 1.3); (34) would give k_θ* ≈ 0.10.
    "alpha_tau": 1.0,
    "k_theta": 1.3,
    # Initial conditions default to zero: the vehicle starts at rest
    "x0": 0.0,
    "y0": 0.0,
    "z0": 0.0,
    "phi0": 0.0,
    "theta0": 0.0,
    "psi0": 0.0,
    **{n: 0.0 for n in ("xdot0", "ydot0", "zdot0", "phidot0", "thetadot0", "psidot0")},
    # The plant is the controller's model unless told otherwise (NOMINAL_OF); no disturbances
    "plant_mass": None,
    "plant_Ixx": None,
    "plant_Iyy": None,
    "plant_Izz": None,
    **{n: 0.0 for n in DISTURBANCE_NAMES},
}
"""Defaults for every canonical name: the paper's Section 6 values, initial pose and rates zero, the plant
equal to the controller's model (None: the nominal value of :data:`NOMINAL_OF`), no disturbance."""

PRESETS: dict[str, dict[str, Any]] = {
    "paper": {**DEFAULTS, "theta0": 1.2},
    "level": dict(DEFAULTS),
}
"""``paper``: Section 6 exactly (θ(0) = 1.2); ``level``: same gains, starting level (θ(0) = 0)."""

POSITIVE = ("mass", "Ixx", "Iyy", "Izz", "k_zeta", "alpha_zeta", "gamma_zeta", "K_eta", "A_eta",
            "tau1", "tau2", "alpha_tau", "k_theta", "plant_mass", "plant_Ixx", "plant_Iyy", "plant_Izz")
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


def is_resolved(values: Mapping[str, Any] | None) -> bool:
    """Whether ``values`` is in :func:`resolve`'s own output form: every canonical name, each a
    NumPy array, ``K_eta`` and ``A_eta`` with their trailing axis of 3 (the Euler axes).

    Only resolve's output (and :func:`broadcast`'s, and slices of them) has this form; the library
    re-checks resolved lanes with it (:func:`blfdsc_jax.sim.rollout.initial_pitch_error`).
    """
    if values is None or set(values) != set(CANONICAL_NAMES):
        return False
    if not all(isinstance(v, np.ndarray) for v in values.values()):
        return False
    return all(values[n].ndim >= 1 and values[n].shape[-1] == 3 for n in VECTOR_NAMES)


def _axes_value(name: str, value: Any, resolved: bool) -> np.ndarray:
    """A diagonal gain (``K_eta``, ``A_eta``) as lanes + (3,): a :class:`per_axis` stacked; a plain
    value (scalar or array of lanes) repeated on the three axes; resolve's own output as it is."""
    if isinstance(value, per_axis):
        return value.stacked(name)
    arr = _as_number(name, value)
    return arr if resolved else np.repeat(arr[..., None], 3, axis=-1)


def resolve(values: Mapping[str, Any] | None = None, *, preset: str | None = None) -> dict[str, np.ndarray]:
    """Complete a mapping of canonical names into float arrays, resolving ``alpha_tau="eq19"``.

    Unknown names and non-numeric values raise :class:`ParameterError`.  Every plain value is a
    value per lane; ``K_eta`` and ``A_eta`` come out with a trailing axis of 3, the Euler axes
    (φ, θ, ψ): a :class:`per_axis` gives one value per axis, a plain value (a scalar or an array of
    lanes, whatever its last dimension) is repeated on the three axes.  Nothing is broadcast
    across names here; :func:`broadcast` does that.

    Resolving is idempotent: a mapping already in the output form (:func:`is_resolved`) comes
    back unchanged, whatever the preset.
    """
    base = dict(DEFAULTS)
    if preset is not None:
        if preset not in PRESETS:
            raise ParameterError(f"preset must be one of {', '.join(PRESETS)}, got {preset!r}")
        base = dict(PRESETS[preset])
    resolved = is_resolved(values)
    values = dict(values or {})
    for name in values:
        if name not in base:
            raise ParameterError(f"unknown parameter {name!r}; known: {', '.join(CANONICAL_NAMES)}")
        if isinstance(values[name], per_axis) and name not in VECTOR_NAMES:
            raise ParameterError(f"{name} takes one value per lane; per_axis is for {' and '.join(VECTOR_NAMES)}")
    base.update(values)
    eq19 = isinstance(base["alpha_tau"], str) and base["alpha_tau"].strip().lower() == EQ19
    out: dict[str, np.ndarray] = {}
    for name, nominal in NOMINAL_OF.items():
        if base[name] is None:
            base[name] = base[nominal]
    for name in CANONICAL_NAMES:
        if name == "alpha_tau" and eq19:
            continue
        if name in VECTOR_NAMES:
            out[name] = _axes_value(name, base[name], resolved)
        else:
            out[name] = _as_number(name, base[name])
    if eq19:
        out["alpha_tau"] = np.asarray(alpha_tau_from_eq19(out["tau1"], out["tau2"]))
    return out


def as_input(values: Mapping[str, Any]) -> dict[str, Any]:
    """Resolved canonical values back in the form :func:`resolve` reads anywhere: ``K_eta`` and
    ``A_eta`` as :class:`per_axis` (so editing one entry cannot change how the others are read)."""
    return {k: per_axis.of(v) if k in VECTOR_NAMES else np.asarray(v) for k, v in values.items()}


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
        plant=Plant(*(leaf(n) for n in PLANT_NAMES)),
    )


def from_params(p: Params) -> dict[str, Any]:
    """Inverse of :func:`to_params`: canonical name → NumPy array, ``K_eta``/``A_eta`` as
    :class:`per_axis` (always, also when the three axes agree), so that
    ``resolve(from_params(p))`` gives back exactly p's values and lanes."""
    return as_input({name: np.asarray(value) for group in p for name, value in zip(group._fields, group)})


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


FINITE_RULE = "must be a finite number"
"""What every canonical value must be first (NaN and ±inf are not values; the CLI's own wording)."""

RULES = {
    **{n: "must be > 0" for n in POSITIVE},
    "theta0": "must satisfy |theta0| < pi/2 (Euler singularity)",
    **{n: FINITE_RULE for n in INITIAL_NAMES if n != "theta0"},
    **{n: FINITE_RULE for n in DISTURBANCE_NAMES},
}
"""Canonical name → the rule its value must satisfy (checked per lane by :func:`invalid_reasons`,
after :data:`FINITE_RULE`, which every name has; k_θ also has to exceed |e_θ(0)|,
:data:`blfdsc_jax.sim.rollout.BARRIER_RULE`)."""


def invalid_reasons(values: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Per-lane boolean masks of rule violations, keyed by a one-line rule text.

    The pitch-barrier rule |e_θ(0)| < k_θ needs the closed loop's η_d(0) and is checked by
    :func:`blfdsc_jax.sim.rollout.initial_pitch_error`.
    """
    out = {}

    def nonfinite(name):  # a NaN or an inf is "not a finite number", whatever the name's own rule
        bad = ~np.isfinite(np.asarray(values[name], dtype=float))
        out[f"{name} {FINITE_RULE}"] = bad.any(axis=-1) if name in VECTOR_NAMES else bad
        return bad

    for name in POSITIVE:
        v = np.asarray(values[name])
        bad = ~(v > 0) & ~nonfinite(name)
        if name in VECTOR_NAMES:
            bad = bad.any(axis=-1)
        if name == "alpha_tau" and np.any(bad):
            out["alpha_tau must be > 0 (derived from (19) as (tau2-1)/tau1 if 'eq19')"] = bad
        else:
            out[f"{name} {RULES[name]}"] = bad
    th = np.asarray(values["theta0"])
    out[f"theta0 {RULES['theta0']}"] = ~(np.abs(th) < math.pi / 2) & ~nonfinite("theta0")
    for name in INITIAL_NAMES + DISTURBANCE_NAMES:
        if name != "theta0":
            nonfinite(name)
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
