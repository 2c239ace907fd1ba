"""Reference trajectories ζ_d(t), ψ_d(t) (Section 3.1, Section 6).

A reference is a pair of JAX functions of time: ``position(t) -> (3,)`` (m) and ``yaw(t) -> ()``
(rad).  Their derivatives ζ̇_d, ζ̈_d (and ψ̇_d where needed) come from forward-mode autodiff in t
(``jax.jvp``), so any jnp-expressible trajectory works without hand-written derivatives.

Built-ins
---------
``involute`` (default)
    Circle involute x_d = 5(cos t + t sin t), y_d = 5(sin t − t cos t), z_d = t, ψ_d = 0.
    **Decision** (docs/paper/errata.md, 2): the paper prints y_d = 5(t sin t − t cos t), which
    is not an involute.
``involute_printed``
    The paper's literal y_d = 5(t sin t − t cos t); its ẏ_d(0) = −5.
``hover``
    ζ_d = (0, 0, 1), ψ_d = 0: a fixed point of the closed loop when started there.
``helix``
    x_d = 2 cos t, y_d = 2 sin t, z_d = 0.5 t, ψ_d = 0.5 sin t (exercises yaw).
``figure8``
    x_d = 3 sin(0.5 t), y_d = 1.5 sin(t), z_d = 1, ψ_d = 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import jax
import jax.numpy as jnp

from .params import ParameterError
from .vec3 import shared


@dataclass(frozen=True, eq=False)
class Reference:
    """A reference trajectory; hashed by identity so it can be static under ``jit``."""

    name: str
    position: Callable  # t -> (3,) m
    yaw: Callable  # t -> () rad
    description: str = ""

    def __call__(self, t):
        """Return (ζ_d, ζ̇_d, ζ̈_d, ψ_d) at time t; derivatives by nested ``jvp`` in t."""
        one = jnp.ones_like(t)

        def vel(s):
            return jax.jvp(self.position, (s,), (one,))

        def pos_vel_acc(s):
            (p, v), (_, a) = jax.jvp(vel, (s,), (one,))
            return p, v, a

        # computed once per evaluation, not once per lane and per fused loop that reads them
        return shared((*pos_vel_acc(t), self.yaw(t)))


def _involute(t):
    return jnp.stack([5.0 * (jnp.cos(t) + t * jnp.sin(t)), 5.0 * (jnp.sin(t) - t * jnp.cos(t)), t])


def _involute_printed(t):
    return jnp.stack([5.0 * (jnp.cos(t) + t * jnp.sin(t)), 5.0 * (t * jnp.sin(t) - t * jnp.cos(t)), t])


def _hover(t):
    z = jnp.zeros_like(t)
    return jnp.stack([z, z, z + 1.0])


def _helix(t):
    return jnp.stack([2.0 * jnp.cos(t), 2.0 * jnp.sin(t), 0.5 * t])


def _figure8(t):
    return jnp.stack([3.0 * jnp.sin(0.5 * t), 1.5 * jnp.sin(t), jnp.ones_like(t)])


def _zero_yaw(t):
    return jnp.zeros_like(t)


REFERENCES: dict[str, Reference] = {
    "involute": Reference("involute", _involute, _zero_yaw,
                          "circle involute 5(cos t + t sin t), 5(sin t - t cos t), t (the paper's printed y_d "
                          "is not one: docs/paper/errata.md, 2)"),
    "involute_printed": Reference("involute_printed", _involute_printed, _zero_yaw,
                                  "paper's printed y_d = 5(t sin t - t cos t)"),
    "hover": Reference("hover", _hover, _zero_yaw, "hold (0, 0, 1)"),
    "helix": Reference("helix", _helix, lambda t: 0.5 * jnp.sin(t),
                       "2cos t, 2sin t, 0.5t, yaw 0.5 sin t"),
    "figure8": Reference("figure8", _figure8, _zero_yaw, "3sin(t/2), 1.5sin t, 1"),
}


def get_reference(ref: str | Reference | Callable) -> Reference:
    """Look up a built-in by name, pass a :class:`Reference` through, or wrap a function of t.

    A bare callable ``f(t) -> (3,)`` is a position reference with ψ_d = 0.  Anything else raises
    :class:`~blfdsc_jax.model.params.ParameterError` (a ``ValueError``), as every bad input does.
    """
    if isinstance(ref, Reference):
        return ref
    if isinstance(ref, str):
        try:
            return REFERENCES[ref]
        except KeyError:
            raise ParameterError(f"reference must be one of {', '.join(REFERENCES)}, got {ref!r}") from None
    if callable(ref):
        return Reference(getattr(ref, "__name__", "custom"), ref, _zero_yaw, "user function")
    raise ParameterError(f"reference must be a name ({', '.join(REFERENCES)}), a Reference or a function of t, "
                         f"got {ref!r}")
