"""Vec3 arithmetic, and the exactness of shared / sincos (they must not change any value)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from blfdsc_jax.model.vec3 import Vec3, each, shared, sincos, stack, vec


def test_arithmetic_matches_numpy(rng):
    a, b = rng.normal(size=3), rng.normal(size=3) + 3.0
    s = rng.normal()
    va, vb = vec(jnp.asarray(a)), vec(jnp.asarray(b))
    cases = [(va + vb, a + b), (va - vb, a - b), (va * vb, a * b), (va / vb, a / b), (-va, -a), (va ** 2, a ** 2),
             (s * va, s * a), (va * s, a * s), (s - va, s - a), (s / vb, s / b), (va + 1.0, a + 1.0),
             (jnp.asarray(b) * va, b * a), (b * va, b * a), (va - b, a - b)]
    for got, want in cases:
        assert isinstance(got, Vec3)
        np.testing.assert_array_equal(np.asarray(got), want)
    np.testing.assert_array_equal(np.asarray(each(jnp.tanh, va)), jnp.tanh(jnp.asarray(a)))
    np.testing.assert_array_equal(stack(va), a)
    with pytest.raises(TypeError):
        va + jnp.ones(4)
    with pytest.raises(TypeError):
        vec(jnp.asarray(1.0))


def test_vec3_is_a_pytree_and_vmaps():
    x = jnp.arange(12.0).reshape(4, 3)
    out = jax.vmap(lambda r: stack(vec(r) * vec(r) + 1.0))(x)
    np.testing.assert_array_equal(out, x * x + 1.0)
    assert len(jax.tree_util.tree_leaves(vec(x[0]))) == 3


def test_shared_and_sincos_are_exact(rng):
    x = jnp.asarray(np.concatenate([rng.uniform(-10, 10, 64), [0.0, np.pi, 1e-300, 1e300]]))
    f = jax.jit(jax.vmap(lambda v: sincos(v)))
    s, c = f(x)
    np.testing.assert_array_equal(s, jax.jit(jnp.sin)(x))
    np.testing.assert_array_equal(c, jax.jit(jnp.cos)(x))
    tree = {"a": x, "b": (x[:3] * 2.0, x[0])}
    for u, v in zip(jax.tree_util.tree_leaves(jax.jit(shared)(tree)), jax.tree_util.tree_leaves(tree)):
        np.testing.assert_array_equal(u, v)
    # derivatives: the same products as JAX's own rules, to any order
    for k in range(3):
        g = lambda v: sincos(v)  # noqa: E731
        h = lambda v: (jnp.sin(v), jnp.cos(v))  # noqa: E731
        for _ in range(k + 1):
            g = (lambda g_: lambda v: jax.jvp(g_, (v,), (jnp.ones_like(v),))[1])(g)
            h = (lambda h_: lambda v: jax.jvp(h_, (v,), (jnp.ones_like(v),))[1])(h)
        for u, v in zip(jax.jit(jax.vmap(g))(x), jax.jit(jax.vmap(h))(x)):
            np.testing.assert_allclose(u, v, rtol=1e-15, atol=1e-300)
