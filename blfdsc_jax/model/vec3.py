"""Three-vectors as triples of scalars: the representation used inside the closed-loop RHS.

A :class:`Vec3` is a ``NamedTuple`` (hence a pytree) of three scalars with elementwise
arithmetic.  Under ``vmap`` every component is a ``(B,)`` array, so the whole right-hand side is
elementwise on ``(B,)`` arrays, instead of building ``(B, 3)`` arrays with ``jnp.stack`` and
indexing them, which made XLA concatenate, transpose and slice between its fused loops.
:func:`shared` / :func:`sincos` make XLA compute a value once rather than once per fused loop.

Inputs may be any length-3 indexable (a ``(3,)`` array, a tuple, a :class:`Vec3`); a scalar
operand broadcasts over the three components.  :func:`stack` turns a :class:`Vec3` back into a
``(3,)`` array at an API boundary.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp


def _parts(b):
    """``b`` as three components: a vector's, or a scalar repeated."""
    if isinstance(b, (Vec3, tuple, list)):
        if len(b) != 3:
            raise TypeError(f"expected 3 components, got {len(b)}")
        return b
    shape = getattr(b, "shape", ())
    if shape == ():
        return b, b, b
    if shape == (3,):
        return b[0], b[1], b[2]
    raise TypeError(f"a Vec3 operand must be a scalar or have shape (3,), got shape {shape}")


class Vec3(NamedTuple):
    """(x, y, z) with elementwise ``+ - * / **`` against a Vec3, a (3,) array or a scalar."""

    x: Any
    y: Any
    z: Any

    __array_ufunc__ = None  # NumPy arrays and scalars defer their binary operators to Vec3

    def __add__(a, b):
        b = _parts(b)
        return Vec3(a.x + b[0], a.y + b[1], a.z + b[2])

    def __radd__(a, b):
        b = _parts(b)
        return Vec3(b[0] + a.x, b[1] + a.y, b[2] + a.z)

    def __sub__(a, b):
        b = _parts(b)
        return Vec3(a.x - b[0], a.y - b[1], a.z - b[2])

    def __rsub__(a, b):
        b = _parts(b)
        return Vec3(b[0] - a.x, b[1] - a.y, b[2] - a.z)

    def __mul__(a, b):
        b = _parts(b)
        return Vec3(a.x * b[0], a.y * b[1], a.z * b[2])

    def __rmul__(a, b):
        b = _parts(b)
        return Vec3(b[0] * a.x, b[1] * a.y, b[2] * a.z)

    def __truediv__(a, b):
        b = _parts(b)
        return Vec3(a.x / b[0], a.y / b[1], a.z / b[2])

    def __rtruediv__(a, b):
        b = _parts(b)
        return Vec3(b[0] / a.x, b[1] / a.y, b[2] / a.z)

    def __pow__(a, n):
        return Vec3(a.x ** n, a.y ** n, a.z ** n)

    def __neg__(a):
        return Vec3(-a.x, -a.y, -a.z)

    def __pos__(a):
        return a


def vec(a) -> Vec3:
    """``a`` (a (3,) array, a length-3 sequence or a Vec3) as a Vec3 (a Vec3 is returned as is)."""
    if isinstance(a, Vec3):
        return a
    if getattr(a, "shape", None) == ():
        raise TypeError("vec() needs 3 components, got a scalar")
    return Vec3(*_parts(a))


def stack(a):
    """A Vec3 as a (3,) array; a (3,) array passes through."""
    if isinstance(a, Vec3):
        return jnp.stack([a.x, a.y, a.z])
    return jnp.asarray(a)


def each(fn, *vs) -> Vec3:
    """``Vec3(fn(v₀[i], v₁[i], ...) for i in 0..2)``: an elementwise function on components."""
    return Vec3(*(fn(*(v[i] for v in vs)) for i in range(3)))


def shared(tree):
    """The identity on a pytree of arrays, computed by XLA once instead of once per consuming loop.

    XLA's fusion counts real sin/cos as cheap and recomputes them inside every fused loop that
    reads them (and fuses a lane-independent value, such as the reference at a shared t, into each
    per-lane loop, recomputing it per lane), although on CPU a float64 sin or cos costs about as
    much as 40 multiplications.  A reduction is never duplicated that way, so each value is passed
    through one: the sum of the value and a zero (exact, except that −0.0 becomes +0.0).
    Differentiable (the tangent takes the same route); harmless where XLA would not duplicate.
    """

    def once(x):
        x = jnp.asarray(x)
        return jnp.sum(jnp.stack([x, jnp.zeros_like(x)]), axis=0)

    return jax.tree_util.tree_map(once, tree)


@jax.custom_jvp
def sincos(x):
    """(sin x, cos x), each computed once (:func:`shared`); derivatives reuse them."""
    return shared((jnp.sin(x), jnp.cos(x)))


@sincos.defjvp
def _sincos_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    s, c = sincos(x)
    return (s, c), (c * dx, -s * dx)
