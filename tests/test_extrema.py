"""Located extrema (sim/extrema.py) on signals with known extrema: a spike narrower than the sample
grid is found to tolerance by refinement on the interpolant, a smooth peak by the parabola alone,
and what cannot be located is said so (never silently under-reported)."""

import jax
import jax.numpy as jnp
import numpy as np

from blfdsc_jax.sim import extrema as E

ALPHA, C = E.NAMES.index("alpha_hat"), E.NAMES.index("c")
N_NUM = 8e-4  # the numerator ‖h‖ of the paper case's spike (trajectory_signals at t ≈ 1.083 s)


def spike(t, t0, d, s=14.6, xp=np, cusp=False):
    """A Lemma-1-like ratio N/D with D = ‖r(t)‖ passing at distance d from 0 at t0 (slope s); or,
    ``cusp``, D = d + 3e-3 √|t − t0| (no parabola describes it, on any grid)."""
    if cusp:
        return N_NUM / (d + 3e-3 * xp.sqrt(xp.abs(t - t0)))
    return N_NUM / xp.sqrt(d ** 2 + (s * (t - t0)) ** 2)


def smooth(t, xp=np):
    """A smooth norm, c-like: its sup 24 + 1 = 25 at t = 0.3."""
    return 24.0 + xp.cos(2 * np.pi * (t - 0.3))


def objectives(t, t0, d, xp=np, cusp=False):
    """(φ, D) of every constant at times t, (M,) -> (M, N) (only c and α̂ vary)."""
    t = xp.atleast_1d(t)
    i = xp.arange(E.N)
    r = spike(t, t0, d, xp=xp, cusp=cusp)[:, None]
    phi = xp.where(i == C, smooth(t, xp=xp)[:, None] ** 2, xp.where(i == ALPHA, -1.0 / r ** 2, -1.0))
    den = xp.where(i == ALPHA, N_NUM / r, xp.inf)
    return phi, den


def run(ts, t0, d, defer, block=8, cusp=False):
    """Fold the samples ts in blocks, refining after each (the stiff scheme's pattern) when defer."""
    tr = E.empty(jnp.float64)
    add, refine = jax.jit(E.add, static_argnums=5), jax.jit(lambda tr: E.refine(tr, evaluate, 1e-12))

    def evaluate(tv):  # the exact signal: what the stiff scheme's dense output stands for
        phi, den = objectives(tv, t0, d, xp=jnp, cusp=cusp)
        return phi[0], den[0]

    for i in range(0, len(ts), block):
        tb = ts[i:i + block]
        phi, den = objectives(tb, t0, d, cusp=cusp)
        pad = block - len(tb)
        tt = np.concatenate([tb, np.zeros(pad)])
        phi, den = np.concatenate([phi, np.zeros((pad, E.N))]), np.concatenate([den, np.ones((pad, E.N))])
        valid = np.arange(block) < len(tb)
        tr = add(tr, jnp.asarray(tt), jnp.asarray(phi), jnp.asarray(den), jnp.asarray(valid), defer)
        if defer:
            tr = refine(tr)
    return tr


def located(tr):
    return np.asarray(E.values(tr.best))


def test_a_spike_between_samples_is_found_on_the_interpolant():
    ts = np.arange(0.0, 2.0001, 1e-3)  # a 1-ms grid
    for t0 in (1.0837, 1.08301, 1.0830004):  # mid-interval, next to a sample, on a sample (to 0.4 µs)
        d = 1.5e-4  # α̂ = N/d ≈ 5.33, 0.1 ms wide: far narrower than the grid
        tr = run(ts, t0, d, defer=True)
        true = N_NUM / d
        sampled = spike(ts, t0, d).max()
        got = located(tr)[ALPHA]
        assert abs(got - true) / true <= E.LOCATE_TOL, (t0, got, true, sampled)
        assert float(tr.gap[ALPHA]) <= E.LOCATE_TOL and not bool(tr.miss[ALPHA])
        assert abs(located(tr)[C] - 25.0) <= 1e-9 * 25.0  # the smooth sup from the samples' parabola
    # the sampled sup alone is far off for the mid-interval spike: what this module exists for
    assert spike(ts, 1.0837, 1.5e-4).max() < 0.4 * N_NUM / 1.5e-4


def test_the_location_does_not_depend_on_where_samples_fall():
    d, t0 = 2e-5, 0.7431  # a 40x deeper spike: α̂ = 40
    vals = [located(run(np.arange(0.0, 1.5, dt) + off, t0, d, defer=True))[ALPHA]
            for dt, off in ((1e-3, 0.0), (1e-3, 3.3e-4), (7e-4, 1e-4), (2e-3, 0.0))]
    np.testing.assert_allclose(vals, N_NUM / d, rtol=E.LOCATE_TOL)


def test_rk4_locates_a_resolved_peak_and_flags_a_spike_narrower_than_its_grid():
    ts = np.arange(0.0, 1.2, 2.5e-5)
    tr = run(ts, 1.0837, 1.5e-4, defer=False, block=200)  # 0.1-ms spike on a 25-µs grid: resolved
    assert abs(located(tr)[ALPHA] - N_NUM / 1.5e-4) / (N_NUM / 1.5e-4) <= E.LOCATE_TOL
    assert not bool(tr.miss[ALPHA]) and float(tr.gap[ALPHA]) <= E.LOCATE_TOL
    tr = run(ts, 1.083712, 2e-7, defer=False, block=200)  # 0.014 µs wide, but D² is a parabola
    assert abs(located(tr)[ALPHA] - N_NUM / 2e-7) / (N_NUM / 2e-7) <= E.LOCATE_TOL
    tr = run(ts, 1.083712, 1e-6, defer=False, block=200, cusp=True)  # a cusp between two samples
    cert = E.certificate(tr, 0.0)
    assert bool(tr.miss[ALPHA]) and not bool(cert["constants_converged"])


def test_the_stiff_scheme_refines_a_cusp_or_says_it_could_not():
    tr = run(np.arange(0.0, 1.2, 1e-3), 1.0837123, 1e-6, defer=True, cusp=True)
    got, true = located(tr)[ALPHA], N_NUM / 1e-6
    if bool(E.certificate(tr, 0.0)["constants_converged"]):
        assert abs(got - true) / true <= 1e-3
    else:
        assert bool(tr.miss[ALPHA]) or float(tr.gap[ALPHA]) > E.LOCATE_TOL
    assert got >= spike(np.arange(0.0, 1.2, 1e-3), 1.0837123, 1e-6, cusp=True).max()


def test_certificate_flags_a_ratio_whose_denominator_is_at_the_integration_error_level():
    tr = run(np.arange(0.0, 1.2, 1e-3), 1.0837, 1.5e-4, defer=True)
    assert bool(E.certificate(tr, 1e-7 + 1e-9)["constants_converged"])  # (atol + rtol)/D = 6.7e-4
    assert not bool(E.certificate(tr, 1e-6 + 1e-8)["constants_converged"])  # 6.7e-3 > RATIO_INT_TOL


def test_vertex_of_a_parabola_and_values():
    t3 = jnp.asarray([0.0, 1.0, 3.0])
    f = lambda t: 2.0 - (t - 1.4) ** 2  # noqa: E731
    tv, fv = E.vertex(t3, f(t3))
    assert abs(float(tv) - 1.4) < 1e-12 and abs(float(fv) - 2.0) < 1e-12
    phi = jnp.asarray([4.0, 4.0, 4.0, -3.0, 1.0, 1.0, -0.25, -0.04, 9.0, 9.0, 1.0, 1.0])
    v = np.asarray(E.values(phi))
    assert v[C] == 2.0 and v[E.NAMES.index("L_z")] == 3.0 and abs(v[ALPHA] - 5.0) < 1e-12
