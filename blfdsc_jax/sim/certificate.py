"""The numerical certificate of an RK4 run: RK4's linear stability on the closed loop's spectrum.

Every ``check_every`` steps the runner linearises its vector field (``jacfwd``, 21×21), takes the
eigenvalues λ and checks RK4's stability function at z = dt λ (:func:`blfdsc_jax.sim.rk4.stability_excess`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.custom_batching import custom_vmap
from jax.flatten_util import ravel_pytree

from . import rk4
from .metrics import Acc


@custom_vmap
def eigvals_lanewise(a):
    """``jnp.linalg.eigvals(a)`` of one matrix; under ``vmap`` on CPU, one LAPACK call per matrix.

    jaxlib 0.10.2's batched CPU ``geev`` fans the batch out over XLA's intra-op thread pool and
    blocks on it (``jax::ParallelBatchMap``); when every pool thread is already running a device's
    computation (several host devices, one per core) all of them wait forever.  A ``lax.map`` of
    single-matrix calls never fans out, costs the same (61 vs 66 µs per 21×21 matrix measured on
    this 2-core machine) and gives bitwise the same eigenvalues.  Other backends keep the batched call.
    """
    return jnp.linalg.eigvals(a)


@eigvals_lanewise.def_vmap
def _eigvals_lanewise_vmap(axis_size, in_batched, a):
    if not in_batched[0]:  # e.g. the primal matrix under a vmap over tangent directions
        return eigvals_lanewise(a), False
    if jax.default_backend() == "cpu":
        return jax.lax.map(eigvals_lanewise, a), True
    return jnp.linalg.eigvals(a), True


def spectrum(acc: Acc, f, t, x):
    """Eigenvalues of ∂f/∂x at (t, x) and whether they were measured (finite Jacobian, live lane).

    A non-finite Jacobian (a dead lane) is replaced by zeros so that the LAPACK call cannot
    misbehave; the lane's event flags already say what happened.  No derivative flows through the
    certificate (``stop_gradient``: sensitivities are of the run, not of its check).
    """
    flat, unravel = ravel_pytree(jax.lax.stop_gradient(x))
    jac = jax.jacfwd(lambda y: ravel_pytree(f(t, unravel(y)))[0])(flat)
    jac = jax.lax.stop_gradient(jac)
    ok = jnp.all(jnp.isfinite(jac)) & acc.alive
    jac = jnp.where(ok, jac, 0.0)
    return eigvals_lanewise(jac), ok


def certify(acc: Acc, lam, ok, dt) -> Acc:
    """Record RK4's linear stability with step ``dt`` on the spectrum ``lam``.

    ``rk4_excess``: :func:`rk4.stability_excess` of the eigenvalues dt λ of ∂f/∂x;
    ``rk4_stiffness``: dt ρ(∂f/∂x) / 2.785 (RK4's real-axis limit), reported for information.
    """
    dtype = acc.rk4_excess.dtype
    z = dt * lam
    excess = rk4.stability_excess(z).astype(dtype)
    stiff = (jnp.max(jnp.abs(z)) / rk4.RK4_REAL_LIMIT).astype(dtype)
    return acc._replace(
        rk4_excess=jnp.where(ok, jnp.maximum(acc.rk4_excess, excess), acc.rk4_excess),
        rk4_stiffness=jnp.where(ok, jnp.maximum(acc.rk4_stiffness, stiff), acc.rk4_stiffness),
    )


def stability_check(acc: Acc, f, t, x, dt) -> Acc:
    """Linearise ẋ = f(t, x) at (t, x) and record RK4's linear stability there with step ``dt``
    (:func:`spectrum` then :func:`certify`): the numerical certificate of a fixed-step run."""
    lam, ok = spectrum(acc, f, t, x)
    return certify(acc, lam, ok, dt)
