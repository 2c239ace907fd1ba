"""Static simulation settings of a rollout: :class:`SimConfig`, the time rules, the run statuses.

Everything here is resolved before tracing (loop lengths, method choices, the reference): a
:class:`SimConfig` is hashable and keys the compiled program (:func:`blfdsc_jax.sim.schemes.compiled`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, NamedTuple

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

SCHEMES = ("rk4", "rodas5p", "rodas4p", "rodas4")
"""Step schemes: ``rk4`` (classical RK4, fixed step or ``dt = "auto"``, the default) and the
L-stable Rosenbrock methods of :mod:`blfdsc_jax.sim.tableaus` (adaptive with ``dt = "auto"``, the
default for them, or a fixed step)."""
STIFF_ALIAS = "rodas5p"
"""What ``scheme = "stiff"`` means (chosen by measurement: docs/guide/schemes.md, "The stiff scheme")."""
STIFF_RTOL, STIFF_ATOL = 1e-7, 1e-9
"""Default tolerances of the adaptive stiff scheme (per state component, Hairer's RMS norm).  Set by
the located constants, not the trajectory: Lemma 1's α̂ peaks where its denominator nearly
vanishes, and there a state error δ moves it by ~δ/D.  Measured on the paper case (10 s, α̂ located
on the dense output): α̂ is off its converged 5.80427 by 1.2e-2, 1.0e-3, 9e-5 at rtol 1e-5, 1e-6,
1e-7 (702, 1,095, 1,663 steps); over a 512-cell k_ζ × θ(0) sweep every constant that rtol 1e-7
certifies (``constants_converged``, 195 of the 497 cells the reference certifies) is within
2.1e-4 of a run at rtol 1e-10 sampled every 5e-5 s, k_req within 4.2e-4 (the targets: 2e-3 and
4e-3).  atol keeps the ratio rtol/atol of before."""
RTOL_EPS = 10
"""The stiff scheme's rtol must be at least this many machine epsilons of the dtype (float32:
1.19e-6, float64: 2.2e-15): an error norm finer than that is round-off, and the steps would be
rejected until they stall."""
STIFF_DT_MAX = 0.05
"""Default largest step of the stiff scheme (s): its error estimate does not see the dense output
between steps, so steps are capped (docs/guide/schemes.md, "The stiff scheme")."""
DEFAULT_SAMPLE_DT = 1e-3
"""Spacing (s) of the metric samples of the stiff scheme, taken from its dense output."""

STATUS = ("ok", "barrier_breached", "filter_escaped", "pitch_exceeded", "numerically_unresolved", "invalid_config")
"""Codes of the ``status`` metric, in order."""


DEFAULT_DT_MAX = 2.5e-4
"""Largest step of ``dt = "auto"`` (s): an accuracy cap, 10x the fixed default (docs/guide/choosing-steps.md)."""
AUTO_SAFETY = 0.8
"""``dt = "auto"`` steps at this fraction of the largest stable step (margin for the stiffness
growing between two spectral checks faster than the cos²θ predictor says)."""
AUTO_MIN_FRACTION = 1e-3
"""A lane of ``dt = "auto"`` that would need a step below ``dt_max`` times this stops and is
reported ``numerically_unresolved`` (``stalled``), instead of running for ever."""


INT32_MAX = 2 ** 31 - 1
"""A run counts its steps, blocks and (stiff scheme) metric samples in int32 (:class:`Timing`)."""
SAMPLE_MARGIN = 64
"""Sample indices a stiff run may compute past its last one (a pass of the sampler's slots)."""


RECORD_SAMPLES = 1001
"""Trajectory samples kept by ``record=True`` unless ``record_every`` is given: the horizon in 1000
intervals (a fixed count keeps one compiled program for every horizon)."""
RECORD_BUFFER_MIN = 1024
"""Smallest trajectory buffer (slots) of a compiled program; larger ones are powers of two."""
RECORD_NUMBERS = 22
"""Numbers a trajectory slot holds: its time and the 21 of the state (:mod:`.record`)."""
RECORD_MEMORY_MAX = 2 ** 29
"""Largest trajectory buffer of a rollout, all its lanes together (bytes, 0.5 GiB): the host copies
and :func:`blfdsc_jax.sim.rollout.trajectory_signals` take a few times that again (a 1.4 GiB buffer,
1e-7 s over 0.5 s, peaked at 6.2 GB)."""


def record_buffer(n: int) -> int:
    """The compiled buffer length for ``n`` wanted samples (0: none): at least
    :data:`RECORD_BUFFER_MIN`, else the next power of two, so that one program serves every
    ``record_every`` up to that many samples (the buffer's length is static, the count traced)."""
    if n <= 0:
        return 0
    return max(RECORD_BUFFER_MIN, 1 << (int(n) - 1).bit_length())



@dataclass(frozen=True)
class Program:
    """What the compiled program depends on (hashable; keys :func:`blfdsc_jax.sim.schemes.compiled`).

    Everything else of a :class:`SimConfig` (horizon, steps, tolerances) is passed to the program
    as traced numbers (:class:`Timing`), so one compilation serves every horizon and step.
    """

    scheme: str
    auto: bool  # RK4: dt = "auto" (another scheme); the stiff scheme: always False (Timing.adaptive)
    reference: Reference
    block: int
    dtype: str
    unroll: int
    safety: float
    n_record: int  # trajectory buffer slots (record_buffer); 0: no trajectory


class Timing(NamedTuple):
    """A run's times, counts and tolerances, traced (replicated over lanes and devices)."""

    horizon: Any  # s
    dt: Any  # s: the fixed step taken, or dt_max with dt = "auto"
    n_steps: Any  # int32: steps of a fixed-step run (0 with dt = "auto")
    record_every: Any  # s: spacing of the recorded samples (0 when not recording)
    rtol: Any  # stiff scheme, adaptive
    atol: Any
    sample_dt: Any  # s: stiff scheme, spacing of the metric samples
    n_samples: Any  # int32: the last sample index (the grid is min(j sample_dt, horizon), j = 0..n)
    adaptive: Any  # bool: stiff scheme, adaptive steps (dt = "auto") rather than fixed ones
    n_record: Any  # int32: trajectory samples wanted (0 when not recording; <= Program.n_record)


@dataclass(frozen=True)
class SimConfig:
    """Simulation settings: the scheme and its step, the horizon, the reference, precision.

    ``dt`` is a fixed RK4 step (rounded down so that horizon/dt is a whole number of steps) or
    ``"auto"``: each batch steps at ``min(dt_max, safety × the largest stable step of its stiffest
    live lane)``, from the spectra measured at every stability check and, between checks, from how
    cos²θ (which sets the attitude loop's stiffness, K_η/(I cos²θ)) has moved since (see
    :func:`blfdsc_jax.sim.auto.batch_functions`).  Only :attr:`program` is compiled in; horizon and
    steps are run-time numbers (:meth:`timing`).
    """

    horizon: float = DEFAULT_HORIZON  # s
    dt: float | str | None = None  # s, rounded so that horizon/dt is an integer; or "auto"; None: the scheme's
    reference: Reference = field(default_factory=lambda: get_reference("involute"))
    check_every: int = DEFAULT_CHECK_EVERY  # steps between stability checks
    record: bool = False  # keep the trajectory (RECORD_SAMPLES samples, or one every record_every s)
    dtype: str = "float64"
    unroll: int = 1  # lax.scan unroll of the inner RK4 loop
    dt_max: float | None = None  # s, "auto" only; None: the scheme's (2.5e-4 RK4, 0.05 stiff)
    safety: float = AUTO_SAFETY  # "auto" only
    record_every: float | None = None  # s, with record=True
    scheme: str = "rk4"
    rtol: float = STIFF_RTOL  # stiff scheme, dt = "auto"
    atol: float = STIFF_ATOL
    sample_dt: float = DEFAULT_SAMPLE_DT  # s, stiff scheme

    def __post_init__(self):
        if self.scheme == "stiff":
            object.__setattr__(self, "scheme", STIFF_ALIAS)
        if self.scheme not in SCHEMES:
            raise P.ParameterError(f"scheme must be one of stiff, {', '.join(SCHEMES)}, got {self.scheme!r}")
        if self.dt is None:
            object.__setattr__(self, "dt", DEFAULT_DT if self.scheme == "rk4" else "auto")
        if self.dt_max is None:
            default = DEFAULT_DT_MAX if self.scheme == "rk4" else STIFF_DT_MAX
            ok = isinstance(self.horizon, (int, float)) and not isinstance(self.horizon, bool) and self.horizon > 0
            object.__setattr__(self, "dt_max", min(default, self.horizon) if ok else default)
        validate_time(self.horizon, self.dt, self.dt_max)
        if self.dtype not in ("float64", "float32"):
            raise P.ParameterError(f"dtype must be float64 or float32, got {self.dtype!r}")
        if self.stiff:
            for name in ("rtol", "atol", "sample_dt"):
                v = getattr(self, name)
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                    raise P.ParameterError(f"{name} must be > 0, got {v!r}")
            finest = RTOL_EPS * float(np.finfo(self.dtype).eps)
            if self.rtol < finest:
                raise P.ParameterError(f"rtol must be >= {RTOL_EPS} eps of {self.dtype} ({finest:.3g}): a finer "
                                       f"relative tolerance is below what {self.dtype} resolves, got {self.rtol!r}")
            if self.sample_dt > self.horizon:
                raise P.ParameterError(f"sample_dt must be <= horizon ({self.horizon}), got {self.sample_dt!r}")
        if isinstance(self.check_every, bool) or int(self.check_every) < 1:
            raise P.ParameterError(f"check_every must be a positive integer, got {self.check_every!r}")
        if not (isinstance(self.safety, (int, float)) and 0 < self.safety <= 1):
            raise P.ParameterError(f"safety must be in (0, 1], got {self.safety!r}")
        if self.record_every is not None:
            v = self.record_every
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and 0 < v <= self.horizon):
                raise P.ParameterError(f"record_every must be > 0 and <= horizon ({self.horizon}), got {v!r}")
            if self.stiff and v < self.sample_dt * (1 - 1e-9):
                raise P.ParameterError(f"record_every must be >= sample_dt ({self.sample_dt:g} s): the stiff scheme "
                                       f"records on its metric sample grid, got {v!r}")
            if not self.stiff and not self.auto and v < self.step * (1 - 1e-9):
                raise P.ParameterError(f"record_every must be >= the step ({self.step:.3g} s): RK4 records at its "
                                       f"step points, got {v!r}")
        self._check_counts()
        self.check_record_memory(1)

    def record_bytes(self, lanes: int = 1) -> int:
        """Bytes of the trajectory buffer of ``lanes`` lanes (0 without ``record``)."""
        return int(lanes) * record_buffer(self.n_record) * RECORD_NUMBERS * jnp.dtype(self.dtype).itemsize

    def check_record_memory(self, lanes: int) -> None:
        """Refuse a trajectory buffer above :data:`RECORD_MEMORY_MAX` for ``lanes`` lanes, saying how
        many samples, how much memory and what would fit."""
        need = self.record_bytes(lanes)
        if need <= RECORD_MEMORY_MAX:
            return
        gib = lambda b: f"{b / 2 ** 30:.3g} GiB"  # noqa: E731
        runs = f"{lanes} run{'s' if lanes != 1 else ''}"
        per = int(lanes) * RECORD_NUMBERS * jnp.dtype(self.dtype).itemsize
        slots = 1 << max(0, (RECORD_MEMORY_MAX // per).bit_length() - 1)  # the largest buffer that fits
        fix = "record fewer runs at once"
        if self.record_every is None:
            raise P.ParameterError(f"record: {runs} x {self.n_record} samples need a {gib(need)} trajectory buffer, "
                                   f"over its {gib(RECORD_MEMORY_MAX)} limit: {fix}")
        if slots >= RECORD_BUFFER_MIN:
            least = _round_up(self.horizon / (slots - 1), 3)
            fix = f"use record_every >= {least:.3g} s" + (" or record fewer runs at once" if lanes > 1 else "")
        raise P.ParameterError(f"record_every: {self.n_record} samples (one every {self.record_every:g} s over "
                               f"{self.horizon:g} s) x {runs} need a {gib(need)} trajectory buffer, over its "
                               f"{gib(RECORD_MEMORY_MAX)} limit: {fix}")

    def _check_counts(self):
        """The counts a run keeps in int32 must fit, with the block and sampler arithmetic past them:
        one line naming the count and what would fit, not an OverflowError from inside the run."""
        what = f"over the {self.horizon:g} s horizon, more than a run's int32 counter holds"
        if not self.auto:
            limit = INT32_MAX - 2 * self.block  # block b's steps b·B ... b·B + B (fixed.py), b up to n/B + 1
            if self.n_steps > limit:
                steps = "steps of the stiff scheme" if self.stiff else "RK4 steps"
                hint = ("use dt auto (its adaptive steps: --dt auto) or a larger dt" if self.stiff else
                        "use dt auto or the stiff scheme (--dt auto, --scheme stiff), or a larger dt")
                raise P.ParameterError(f"dt: {self.n_steps} {steps} of {self.step:.3g} s {what} ({limit}): {hint}")
        elif not self.stiff:
            fewest = int(math.ceil(self.horizon / self.dt_max - 1e-9))  # dt auto never steps above dt_max
            if fewest > INT32_MAX:
                raise P.ParameterError(f"dt_max: at least {fewest} RK4 steps of {self.dt_max:g} s {what} "
                                       f"({INT32_MAX}): use the stiff scheme (--scheme stiff) or a larger dt_max")
        if self.stiff and self.n_samples > INT32_MAX - SAMPLE_MARGIN:
            raise P.ParameterError(f"sample_dt: {self.n_samples} metric samples of the stiff scheme, one every "
                                   f"{self.sample_dt:g} s, {what} ({INT32_MAX - SAMPLE_MARGIN}): "
                                   "use a larger sample_dt (--sample-dt)")

    @property
    def auto(self) -> bool:
        """RK4: the stiffness-controlled step; stiff scheme: adaptive steps (rtol, atol)."""
        return isinstance(self.dt, str) and self.dt == "auto"

    @property
    def stiff(self) -> bool:
        return self.scheme != "rk4"

    @property
    def block(self) -> int:
        """Steps per check block (the stability check runs at the start of every block)."""
        return int(self.check_every)

    @property
    def n_steps(self) -> int:
        """Steps taken: the smallest whole number with step <= dt."""
        self._fixed("n_steps")
        return max(1, int(math.ceil(self.horizon / self.dt - 1e-9)))

    @property
    def n_blocks(self) -> int:
        """Blocks of steps (the last one may be partly empty)."""
        self._fixed("n_blocks")
        return -(-self.n_steps // self.block)

    @property
    def step(self) -> float:
        """The step actually taken, horizon / n_steps (<= the requested dt, never larger)."""
        self._fixed("step")
        return self.horizon / self.n_steps

    @property
    def n_record(self) -> int:
        """Trajectory samples kept (0 without ``record``): t = 0, record_every, ..., the horizon."""
        if not self.record:
            return 0
        if self.record_every is None:
            return RECORD_SAMPLES
        return int(math.ceil(self.horizon / self.record_every - 1e-9)) + 1

    @property
    def record_spacing(self) -> float:
        """Seconds between recorded samples (the last interval may be shorter)."""
        if not self.record:
            return 0.0
        if self.record_every is not None:
            return float(self.record_every)
        return self.horizon / (RECORD_SAMPLES - 1)

    @property
    def n_samples(self) -> int:
        """Stiff scheme: the last index of the metric sample grid min(j sample_dt, horizon)."""
        return int(math.ceil(self.horizon / self.sample_dt - 1e-9))

    @property
    def dt_text(self) -> str:
        if self.stiff:
            steps = (f"adaptive steps <= {self.dt_max:g} s, rtol {self.rtol:g}, atol {self.atol:g}" if self.auto
                     else f"fixed step {self.step:.3g} s")
            return f"{self.scheme}, {steps}, metrics sampled every {self.sample_dt:g} s"
        return f"dt auto <= {self.dt_max:g} s" if self.auto else f"dt {self.step:.3g} s"

    @property
    def program(self) -> Program:
        """The static part.  The stiff scheme's adaptive and fixed steps are one program (the choice
        is traced, :attr:`Timing.adaptive`): a few selects per attempt, one compilation fewer."""
        return Program(scheme=self.scheme, auto=self.auto and not self.stiff, reference=self.reference, block=self.block,
                       dtype=self.dtype, unroll=int(self.unroll), safety=float(self.safety),
                       n_record=record_buffer(self.n_record))

    def timing(self) -> Timing:
        """The run-time numbers of this config, as arrays of its dtype (int32 for counts)."""
        dtype = jnp.dtype(self.dtype)
        f = lambda v: jnp.asarray(v, dtype)  # noqa: E731
        i = lambda v: jnp.asarray(v, jnp.int32)  # noqa: E731
        dt, n = (self.dt_max, 0) if self.auto else (self.step, self.n_steps)
        return Timing(f(self.horizon), f(dt), i(n), f(self.record_spacing), f(self.rtol), f(self.atol),
                      f(self.sample_dt), i(self.n_samples), jnp.asarray(self.stiff and self.auto), i(self.n_record))

    def _fixed(self, what):
        if self.auto:
            raise AttributeError(f"SimConfig.{what} is per lane with dt = 'auto' (see the n_steps metric)")


def _round_up(x: float, digits: int) -> float:
    """x rounded up to ``digits`` significant digits (a bound the user can type back)."""
    if x <= 0:
        return x
    scale = 10.0 ** (math.floor(math.log10(x)) - digits + 1)
    return math.ceil(x / scale * (1 - 1e-12)) * scale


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


def make_config(*, horizon=DEFAULT_HORIZON, dt=None, reference="involute", check_every=DEFAULT_CHECK_EVERY,
                record=False, dtype="float64", unroll=1, dt_max=None, safety=AUTO_SAFETY,
                record_every=None, scheme="rk4", rtol=None, atol=None, sample_dt=None) -> SimConfig:
    """A :class:`SimConfig` from loosely typed arguments (numbers coerced, the reference looked up).

    ``dt_max``, ``rtol``, ``atol`` and ``sample_dt`` are None unless the caller sets them (then the
    scheme's defaults: :data:`DEFAULT_DT_MAX`/:data:`STIFF_DT_MAX`, :data:`STIFF_RTOL`,
    :data:`STIFF_ATOL`, :data:`DEFAULT_SAMPLE_DT`); one that would change nothing is refused
    (:func:`check_unused`)."""
    if dtype in (np.float64, jnp.float64):
        dtype = "float64"
    elif dtype in (np.float32, jnp.float32):
        dtype = "float32"
    opt = lambda v: None if v is None else _as_float(v)  # noqa: E731
    given = {k for k, v in (("dt_max", dt_max), ("rtol", rtol), ("atol", atol), ("sample_dt", sample_dt))
             if v is not None}
    or_default = lambda v, default: default if v is None else _as_float(v)  # noqa: E731
    cfg = SimConfig(horizon=_as_float(horizon), dt=opt(dt),
                    reference=get_reference(reference), check_every=int(check_every), record=bool(record),
                    dtype=str(dtype), unroll=int(unroll), dt_max=opt(dt_max), safety=_as_float(safety),
                    record_every=opt(record_every), scheme=str(scheme), rtol=or_default(rtol, STIFF_RTOL),
                    atol=or_default(atol, STIFF_ATOL), sample_dt=or_default(sample_dt, DEFAULT_SAMPLE_DT))
    check_unused(cfg, given)
    return cfg


STIFF_ONLY = ("rtol", "atol", "sample_dt")
"""Settings of the stiff scheme alone (its tolerances also certify its fixed steps)."""


def check_unused(cfg: SimConfig, given) -> None:
    """The one rule for settings that would change nothing: ``rtol``, ``atol`` and ``sample_dt`` only
    with the stiff scheme, ``dt_max`` only with ``dt = "auto"``; ``given`` names the ones set."""
    for name in STIFF_ONLY:
        if name in given and not cfg.stiff:
            raise P.ParameterError(f"{name} applies only to the stiff scheme, and this run's scheme is {cfg.scheme}: "
                                   f"leave {name} out or use the stiff scheme")
    if "dt_max" in given and not cfg.auto:
        raise P.ParameterError(f"dt_max applies only with dt = auto, and this run's dt is fixed ({cfg.step:.3g} s): "
                               "leave dt_max out or use dt auto")


