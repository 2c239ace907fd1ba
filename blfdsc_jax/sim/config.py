"""Static simulation settings of a rollout: :class:`SimConfig`, the time rules, the run statuses.

Everything here is resolved before tracing (loop lengths, method choices, the reference): a
:class:`SimConfig` is hashable and keys the compiled program (:func:`blfdsc_jax.sim.schemes.compiled`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import jax.numpy as jnp
import numpy as np

from ..model import params as P
from ..model.references import Reference, get_reference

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
    :func:`blfdsc_jax.sim.auto.batch_functions`).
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


