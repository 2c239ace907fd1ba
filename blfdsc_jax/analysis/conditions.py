"""Gain-condition analysis of Theorem 1, (46)-(48), (16)-(17), (32)-(34); pure and vmappable.

Conditions (46)-(48) hold for some split k_ζ = k_ζ1 + k_ζ2 + k_ζ3 + k_ζ4 (all > 0) and
k_τ1 + k_τ2 + k_τ3 = 1 (all > 0) exactly when k_ζ > k_req, with m = λ_min(M_q) (the mass),
a = λ_min(A_η), D = δ²/(4 m²), c₀ = min(α_ζ, γ_ζ):

    k_req = β²/(4 m) (1 + 1/a) + s(D),   s(D) = 2√D if √D ≤ c₀ else c₀ + D/c₀.

(48) needs k_ζ3 > β²/(4 m a); (47) needs k_ζ4 > β²/(4 m k_τ1) with k_τ1 → 1; (46) is
min(k_ζ1, α_ζ, γ_ζ) k_ζ2 > D (k = m min(k_ζ1, α_ζ, γ_ζ)).
"""

from __future__ import annotations

import math

import jax.numpy as jnp

from ..model.params import G

BINDING_CODES = (46, 47, 48)


def delta_bar(mass, alpha_zeta, gamma_zeta):
    """Analytic δ̄ = m √(α_ζ² + α_ζ⁴ + (α_ζ + γ_ζ)²) with ‖χ‖ ≤ δ̄ ‖z_ζ‖ for every state.

    From ė_ζ = r_ζ − α_ζ tanh e_ζ − tanh e_f, Sech² ≤ 1 and Cauchy-Schwarz.
    """
    a, g = alpha_zeta, gamma_zeta
    return mass * jnp.sqrt(a * a + a ** 4 + (a + g) ** 2)


def required_gain(mass, A_min, alpha_zeta, gamma_zeta, delta, beta):
    """Infimum k_req of k_ζ over feasible splits, its three terms, and the optimal split.

    Returns a dict: ``k_req``, ``term46``, ``term47``, ``term48`` and the split at the boundary
    ``k_zeta1..k_zeta4`` (summing to k_req).
    """
    D = delta * delta / (4.0 * mass * mass)
    c0 = jnp.minimum(alpha_zeta, gamma_zeta)
    sD = jnp.sqrt(D)
    inner = sD <= c0
    k1 = jnp.where(inner, sD, c0)
    k2 = jnp.where(inner, sD, D / c0)
    term47 = beta * beta / (4.0 * mass)
    term48 = term47 / A_min
    term46 = k1 + k2
    return dict(k_req=term46 + term47 + term48, term46=term46, term47=term47, term48=term48,
                k_zeta1=k1, k_zeta2=k2, k_zeta3=term48, k_zeta4=term47)


def analyse(k_zeta, mass, A_min, alpha_zeta, gamma_zeta, k_theta, *, c, S_x, S_y, L_z, delta_hat,
            alpha_hat, max_zdd_d):
    """Per-inequality booleans and margins from measured bounds and gains (docs/paper/errata.md, 14-15).

    Every input is a scalar (or equally shaped arrays); the result is a dict of arrays.
    """
    out = {}
    # (32)-(34): ρ = arctan((S_x + S_y)/L_z), k_θ* = π/2 − ρ; undefined (ρ = π/2) if L_z ≤ 0
    rho = jnp.where(L_z > 0, jnp.arctan((S_x + S_y) / jnp.where(L_z > 0, L_z, 1.0)), math.pi / 2)
    out["rho"] = rho
    out["k_theta_star"] = math.pi / 2 - rho
    out["k_theta_ok"] = k_theta <= out["k_theta_star"]
    # (16)-(17)
    out["eps_zdd"] = max_zdd_d
    out["cond16"] = max_zdd_d < G
    out["cond17"] = k_zeta < G - max_zdd_d
    # (46)-(48)
    beta = alpha_hat * c
    out["beta"] = beta
    d_bar = delta_bar(mass, alpha_zeta, gamma_zeta)
    out["delta_bar"] = d_bar
    req = required_gain(mass, A_min, alpha_zeta, gamma_zeta, d_bar, beta)
    req_hat = required_gain(mass, A_min, alpha_zeta, gamma_zeta, delta_hat, beta)
    out["k_req"] = req["k_req"]
    out["k_req_hat"] = req_hat["k_req"]
    out["conditions_margin"] = k_zeta / req["k_req"]
    out["conditions_margin_hat"] = k_zeta / req_hat["k_req"]
    out["conditions_hold"] = k_zeta > req["k_req"]
    out["conditions_hold_hat"] = k_zeta > req_hat["k_req"]
    # the optimal split at k_ζ: the boundary split scaled by k_ζ/k_req (feasible when k_ζ > k_req)
    scale = k_zeta / req["k_req"]
    for i in range(1, 5):
        out[f"k_zeta{i}"] = req[f"k_zeta{i}"] * scale
    terms = jnp.stack([req["term46"], req["term47"], req["term48"]])
    out["binding"] = jnp.asarray(BINDING_CODES)[jnp.argmax(terms)]
    terms_hat = jnp.stack([req_hat["term46"], req_hat["term47"], req_hat["term48"]])
    out["binding_hat"] = jnp.asarray(BINDING_CODES)[jnp.argmax(terms_hat)]
    return out


def split_feasible(k_zeta, mass, A_min, alpha_zeta, gamma_zeta, delta, beta, k1, k2, k3, k4, kt1):
    """Direct check of (46)-(48) for a given split (NumPy or JAX arrays); for tests."""
    ksum_ok = abs(k1 + k2 + k3 + k4 - k_zeta) <= 1e-12 * max(1.0, abs(k_zeta))
    k = mass * min(k1, alpha_zeta, gamma_zeta)
    c46 = k * k2 > delta ** 2 / (4.0 * mass)
    c47 = kt1 * k4 > beta ** 2 / (4.0 * mass)
    c48 = A_min > beta ** 2 / (4.0 * k3 * mass)
    return bool(ksum_ok and c46 and c47 and c48 and 0 < kt1 < 1 and min(k1, k2, k3, k4) > 0)
