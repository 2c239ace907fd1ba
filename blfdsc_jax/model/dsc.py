"""Dynamic-surface filter (18)-(22) on the desired attitude.

τ₁ η̈_c + τ₂ η̇_c = α_τ (η_d − η_c) (18), started at η_c(0) = η_d(0), η̇_c(0) = 0 (**Decision**:
the printed initial condition is garbled).  Its poles are the roots of τ₁ s² + τ₂ s + α_τ; with
(19) τ₂ = α_τ τ₁ + 1 they are −1/τ₁ and −α_τ.
"""

from __future__ import annotations

from .params import alpha_tau_from_eq19, eq19_residual  # noqa: F401  (re-exported: (19) lives here)


def filter_accel(eta_d, eta_c, eta_c_dot, tau1, tau2, alpha_tau):
    """(18) solved for η̈_c = (α_τ (η_d − η_c) − τ₂ η̇_c) / τ₁."""
    return (alpha_tau * (eta_d - eta_c) - tau2 * eta_c_dot) / tau1


def filter_error(eta_d, eta_c):
    """(20) η̃ = η_d − η_c."""
    return eta_d - eta_c


def filter_surface(eta_tilde, eta_tilde_dot, alpha_tau):
    """(21) r_τ = (η̃)˙ + α_τ η̃."""
    return eta_tilde_dot + alpha_tau * eta_tilde
