"""Sobol sensitivity indices from a Saltelli design, with bootstrap intervals.

The design (:func:`blfdsc_jax.study.sampling.make_design` with ``indices``) holds, per grid cell,
the n points of matrix A, the n of B and, for each sampled parameter i, the n of AB_i (A with
column i taken from B).  From the outputs f(A), f(B), f(AB_i) the first-order index S_i (the share
of Var Y explained by x_i alone) and the total index S_Ti (x_i with all its interactions) are

    S_i  = mean(f(B) (f(AB_i) − f(A))) / V,     S_Ti = mean((f(A) − f(AB_i))²) / (2 V),

V the variance of f over A and B together, the outputs first centred on their mean over A and B:
the estimators of Saltelli et al. (2010), Table 2 (b) and (f), exactly as ``scipy.stats.sobol_indices``
computes them (its default ``saltelli_2010``; tests/test_monte_carlo.py checks that the two agree to
round-off).  It is reimplemented here, not called, because a row j of the design whose run is
numerically unresolved or invalid (or whose metric is not finite) has no output: such rows are
dropped from A, B and every AB_i together (counted, ``dropped``), which leaves an n that is no
longer a power of 2, and the intervals must be reproducible: they come from
``scipy.stats.bootstrap`` (BCa, rows resampled with replacement) seeded from the study's seed.

Targets: ``success`` (1 where the status is ok, 0 for the other decided runs), a boolean metric
(as 0/1) or a number metric.  A target that is constant over the kept rows has no variance to
share out: its indices are reported as undefined (null), with the reason.
"""

from __future__ import annotations

import numpy as np

N_RESAMPLES = 999
"""Bootstrap resamples per target and cell (scipy's default for ``SobolResult.bootstrap``)."""
CONFIDENCE = 0.95


def saltelli_2010(f_a: np.ndarray, f_b: np.ndarray, f_ab: np.ndarray, axis: int = -1):
    """(S, S_T), each of shape (d,) + the batch shape: first-order and total indices from outputs
    ``f_a``, ``f_b`` (..., n) and ``f_ab`` (d, ..., n), reduced over ``axis`` (the rows; -1)."""
    f_a, f_b, f_ab = (np.moveaxis(np.asarray(x, float), axis, -1) for x in (f_a, f_b, f_ab))
    mean = 0.5 * (f_a.mean(-1) + f_b.mean(-1))
    f_a, f_b, f_ab = f_a - mean[..., None], f_b - mean[..., None], f_ab - mean[..., None]
    var = 0.5 * ((f_a ** 2).mean(-1) + (f_b ** 2).mean(-1))  # np.var over A and B together (both centred)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.mean(f_b * (f_ab - f_a), axis=-1) / var
        st = 0.5 * np.mean((f_a - f_ab) ** 2, axis=-1) / var
    return s, st


def indices(f_a, f_b, f_ab, names, seed: int = 0, n_resamples: int = N_RESAMPLES,
            confidence: float = CONFIDENCE) -> dict:
    """First-order and total Sobol indices of one output with respect to ``names``, with bootstrap
    intervals: ``{"n_used", "dropped", "first_order": {name: {"value", "ci95"}}, "total_order": ...}``.

    ``f_a``, ``f_b``: (n,) outputs at A and B; ``f_ab``: (d, n) at each AB_i; NaN marks a row
    without output (the whole row j is then dropped).  Undefined indices (fewer than 2 rows kept,
    or a constant output) are None, with ``note`` saying why.
    """
    from scipy import stats

    f_a, f_b, f_ab = np.asarray(f_a, float), np.asarray(f_b, float), np.asarray(f_ab, float)
    keep = np.isfinite(f_a) & np.isfinite(f_b) & np.all(np.isfinite(f_ab), axis=0)
    f_a, f_b, f_ab = f_a[keep], f_b[keep], f_ab[:, keep]
    n = int(keep.sum())
    out = {"n_used": n, "dropped": int(keep.size - n), "confidence": confidence}
    empty = {k: {nm: {"value": None, "ci95": None} for nm in names} for k in ("first_order", "total_order")}
    if n < 2:
        return {**out, **empty, "note": f"{n} row(s) of the design have an output in A, B and every AB_i"}
    if np.ptp(np.concatenate([f_a, f_b])) == 0:
        return {**out, **empty, "note": f"the output is constant ({float(f_a[0]):g}) over A and B: no variance to share"}
    s, st = saltelli_2010(f_a, f_b, f_ab)

    def statistic(idx, axis=-1):  # idx: (..., n) resampled rows
        idx = np.moveaxis(np.asarray(idx), axis, -1)
        s_, st_ = saltelli_2010(f_a[idx], f_b[idx], f_ab[:, idx])
        return np.stack([s_, st_])  # (2, d, ...)

    with np.errstate(divide="ignore", invalid="ignore"):
        import warnings

        with warnings.catch_warnings():  # a resample of a near-constant output: that interval is NaN (None)
            warnings.simplefilter("ignore")
            boot = stats.bootstrap((np.arange(n),), statistic, vectorized=True, n_resamples=n_resamples,
                                   confidence_level=confidence, method="BCa", rng=np.random.default_rng(seed))
    lo, hi = np.asarray(boot.confidence_interval.low), np.asarray(boot.confidence_interval.high)
    # a parameter with no effect at all (f(AB_i) = f(A) row by row) has the index 0 in every resample:
    # BCa's acceleration is then 0/0 (NaN); the interval of a constant bootstrap distribution is that value
    dist = np.asarray(boot.bootstrap_distribution)
    flat = np.ptp(dist, axis=-1) == 0
    lo, hi = np.where(flat & ~np.isfinite(lo), dist[..., 0], lo), np.where(flat & ~np.isfinite(hi), dist[..., 0], hi)

    def num(x):
        x = float(x)
        return x if np.isfinite(x) else None

    def entry(k, vals):
        return {nm: {"value": num(vals[i]), "ci95": [num(lo[k, i]), num(hi[k, i])]} for i, nm in enumerate(names)}

    return {**out, "first_order": entry(0, s), "total_order": entry(1, st)}


def target_values(ds_cell, target: str) -> np.ndarray:
    """The output of ``target`` along a cell's ``sample`` dimension: NaN where a run is undecided
    (invalid or numerically unresolved) or its value is not finite."""
    from ..sim.config import STATUS

    status = np.asarray(ds_cell["status"].values)
    decided = (status != STATUS.index("invalid_config")) & (status != STATUS.index("numerically_unresolved"))
    if target == "success":
        y = (status == STATUS.index("ok")).astype(float)
    else:
        y = np.asarray(ds_cell[target].values, float)
    return np.where(decided & np.isfinite(y), y, np.nan)


def design_indices(y: np.ndarray, block: np.ndarray, names, seed: int) -> dict:
    """:func:`indices` of the outputs ``y`` of a Saltelli design whose rows are labelled ``block``
    (``A``, ``B``, ``AB:<name>``, :func:`blfdsc_jax.study.sampling.make_design`)."""
    f_a, f_b = y[block == "A"], y[block == "B"]
    f_ab = np.stack([y[block == f"AB:{nm}"] for nm in names])
    return indices(f_a, f_b, f_ab, list(names), seed=seed)
