"""Closed form of (46)-(48) against brute force over splits."""


import numpy as np
import pytest

from blfdsc_jax.analysis import conditions as C


def brute_force_feasible(k_zeta, mass, A_min, alpha, gamma, delta, beta, n=70):
    """Search k_ζ1..k_ζ3 on a grid (k_ζ4 = rest) and k_τ1 near 1; True if some split satisfies (46)-(48)."""
    g = np.linspace(k_zeta / n / 10, k_zeta, n)
    k1, k2, k3 = np.meshgrid(g, g, g, indexing="ij")
    k4 = k_zeta - k1 - k2 - k3
    best = False
    for kt1 in (0.9, 0.99, 0.999999):
        c46 = mass * np.minimum(np.minimum(k1, alpha), gamma) * k2 > delta ** 2 / (4 * mass)
        c47 = kt1 * k4 > beta ** 2 / (4 * mass)
        c48 = A_min > beta ** 2 / (4 * k3 * mass)
        ok = c46 & c47 & c48 & (k4 > 0)
        best |= bool(ok.any())
    return best


@pytest.mark.parametrize("seed", range(12))
def test_closed_form_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    mass = rng.uniform(0.2, 2.0)
    A_min = rng.uniform(0.5, 60.0)
    alpha, gamma = rng.uniform(0.2, 3.0, size=2)
    delta = rng.uniform(0.0, 3.0) * mass
    beta = rng.uniform(0.0, 3.0)
    req = C.required_gain(mass, A_min, alpha, gamma, delta, beta)
    k_req = float(req["k_req"])
    # 10 % either side of the boundary: the grid resolves that margin (spacing k_ζ/70)
    assert brute_force_feasible(1.1 * k_req, mass, A_min, alpha, gamma, delta, beta)
    assert not brute_force_feasible(0.9 * k_req, mass, A_min, alpha, gamma, delta, beta)
    # the reported optimal split (computed with the analytic δ̄) at k_ζ > k_req satisfies (46)-(48)
    d_bar = float(C.delta_bar(mass, alpha, gamma))
    k_req_bar = float(C.required_gain(mass, A_min, alpha, gamma, d_bar, beta)["k_req"])
    kz = 1.02 * k_req_bar
    an = C.analyse(kz, mass, A_min, alpha, gamma, 1.0, c=1.0, S_x=0.0, S_y=0.0, L_z=1.0, delta_hat=delta,
                   alpha_hat=beta, max_zdd_d=0.0)
    split = [float(an[f"k_zeta{i}"]) for i in range(1, 5)]
    assert abs(sum(split) - kz) < 1e-9 * kz
    assert C.split_feasible(kz, mass, A_min, alpha, gamma, d_bar, beta, *split, kt1=1 - 1e-9)
    assert bool(an["conditions_hold"])
    assert bool(an["conditions_hold_hat"]) == (kz > k_req)


def test_both_branches_of_s():
    # √D ≤ c₀: s = 2√D;   √D > c₀: s = c₀ + D/c₀ (continuous at √D = c₀)
    m, a, g = 1.0, 1.0, 1.0
    for delta in (0.5, 2.0, 5.0):
        D = delta ** 2 / 4
        expect = 2 * np.sqrt(D) if np.sqrt(D) <= 1 else 1 + D
        assert np.isclose(float(C.required_gain(m, 10.0, a, g, delta, 0.0)["k_req"]), expect)


def test_delta_bar_formula():
    assert np.isclose(float(C.delta_bar(0.5, 2.0, 3.0)), 0.5 * np.sqrt(4 + 16 + 25))


def test_binding_term():
    an = C.analyse(10.0, 1.0, 0.05, 1.0, 1.0, 1.0, c=1.0, S_x=0, S_y=0, L_z=1.0, delta_hat=0.01, alpha_hat=1.0,
                   max_zdd_d=0.0)
    assert int(an["binding"]) == 48  # tiny A_η makes (48) dominate
    an = C.analyse(10.0, 1.0, 50.0, 1.0, 1.0, 1.0, c=1.0, S_x=0, S_y=0, L_z=1.0, delta_hat=0.01, alpha_hat=4.0,
                   max_zdd_d=0.0)
    assert int(an["binding"]) == 47
