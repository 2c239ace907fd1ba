"""Probabilities with exact intervals: what a sampled study's runs say, per grid cell.

For each grid cell (or the study's one cell) the samples are counted (:func:`summarize`):

* ``status``: the runs that reached a verdict (*decided*: neither an invalid configuration nor
  numerically unresolved) by their status, ok / barrier breached / filter escaped / pitch exceeded,
  each as ``count`` of ``of`` = the decided runs, ``fraction`` and the exact Clopper-Pearson 95 %
  interval of the probability (:func:`clopper_pearson`), and where some runs are unresolved
  ``ci95_unresolved_either_way`` (as for the metrics below); the numerically unresolved and the invalid
  configurations are counted apart, as fractions of all ``n`` samples (with their intervals), and
  are never counted as successes or failures;
* ``metrics``: every boolean metric (blf_held, pitch_held, conditions_hold, ...) likewise over the
  decided runs; where some runs are unresolved, ``ci95_unresolved_either_way`` widens the interval
  to what it would be if each unresolved run had gone either way (the lower end as if all failed,
  the upper as if all held, over decided + unresolved runs);
* ``values``: quantiles of the main number metrics over the decided runs with a finite value.

A Saltelli design counts its A and B points (2n samples of the distribution); the AB_i points,
which repeat A's values in all but one coordinate, are used by the indices only
(:mod:`blfdsc_jax.study.sobol`).  The intervals treat the samples as independent draws: for random
points they are exact; for scrambled Sobol and Latin-hypercube points, whose estimates of a
probability vary no more than independent draws' do (and less for a smooth region boundary),
they are conservative.
"""

from __future__ import annotations

import json
import math

import numpy as np

from ..sim.config import STATUS

CONFIDENCE = 0.95
INTERVAL = "Clopper-Pearson (exact binomial)"
OUTCOMES = ("ok", "barrier_breached", "filter_escaped", "pitch_exceeded")
"""The statuses of a decided run (counted over the decided runs)."""
APART = ("numerically_unresolved", "invalid_config")
"""The statuses that are no verdict (counted over all samples, never as successes or failures)."""
VALUES = ("rms_position_error", "final_position_error", "max_abs_pitch", "barrier_ratio", "filter_error",
          "conditions_margin", "max_abs_e_theta")
QUANTILES = (0.05, 0.5, 0.95)


def clopper_pearson(k, n, confidence: float = CONFIDENCE):
    """The exact (Clopper-Pearson) interval of a binomial probability from ``k`` successes in ``n``
    trials: (lo, hi) with lo = B(α/2; k, n − k + 1), hi = B(1 − α/2; k + 1, n − k) (Beta
    quantiles), lo = 0 at k = 0, hi = 1 at k = n; NaN for n = 0.  Arrays broadcast."""
    from scipy.stats import beta

    k, n = np.asarray(k, float), np.asarray(n, float)
    if np.any((k < 0) | (k > n)):
        raise ValueError("clopper_pearson needs 0 <= k <= n")
    alpha = 1.0 - confidence
    with np.errstate(invalid="ignore", divide="ignore"):
        lo = np.where(k > 0, beta.ppf(alpha / 2, k, n - k + 1), 0.0)
        hi = np.where(k < n, beta.ppf(1 - alpha / 2, k + 1, n - k), 1.0)
    lo, hi = np.where(n > 0, lo, np.nan), np.where(n > 0, hi, np.nan)
    return (float(lo), float(hi)) if lo.ndim == 0 else (lo, hi)


def _num(x):
    x = float(x)
    return x if math.isfinite(x) else None


def proportion(k: int, of: int) -> dict:
    """``{"count", "of", "fraction", "ci95"}`` (fraction and interval null when ``of`` is 0)."""
    lo, hi = clopper_pearson(k, of)
    return {"count": int(k), "of": int(of), "fraction": _num(k / of) if of else None,
            "ci95": [_num(lo), _num(hi)] if of else None}


def _decided(k: int, nd: int, nu: int) -> dict:
    """:func:`proportion` of ``k`` among ``nd`` decided runs; with ``nu`` unresolved runs also the
    interval if each had gone either way (the lower end as if none held, the upper as if all did)."""
    entry = proportion(k, nd)
    if nu:
        lo, _ = clopper_pearson(k, nd + nu)
        _, hi = clopper_pearson(k + nu, nd + nu)
        entry["ci95_unresolved_either_way"] = [_num(lo), _num(hi)]
    return entry


def counted(ds) -> np.ndarray:
    """Which points along ``sample`` are samples of the distribution: all of a plain design's, the
    A and B blocks of a Saltelli design."""
    if "sample_block" not in ds.coords:
        return np.ones(ds.sizes["sample"], bool)
    block = np.asarray(ds["sample_block"].values).astype(str)
    return (block == "A") | (block == "B")


def cell_summary(cell, use: np.ndarray) -> dict:
    """The counts, fractions and intervals of one grid cell (a dataset with only ``sample`` left)."""
    status = np.asarray(cell["status"].values)[use]
    n = int(status.size)
    unres = status == STATUS.index("numerically_unresolved")
    inval = status == STATUS.index("invalid_config")
    decided = ~unres & ~inval
    nd, nu = int(decided.sum()), int(unres.sum())
    out = {"n": n, "decided": nd, "unresolved": nu, "invalid": int(inval.sum())}
    reasons = np.asarray(cell["invalid_reason"].values).astype(str)[use]
    rules, counts = np.unique(reasons[reasons != ""], return_counts=True)
    if len(rules):
        out["invalid_reasons"] = {str(r): int(c) for r, c in zip(rules, counts)}
    out["status"] = {s: _decided(int((status == STATUS.index(s)).sum()), nd, nu) for s in OUTCOMES}
    out["status"].update({s: proportion(int((status == STATUS.index(s)).sum()), n) for s in APART})
    out["metrics"] = {name: _decided(int((np.asarray(cell[name].values)[use].astype(bool) & decided).sum()), nd, nu)
                      for name in _bools(cell)}
    values = {}
    for name in VALUES:
        if name not in cell:
            continue
        v = np.asarray(cell[name].values, float)[use]
        v = v[decided & np.isfinite(v)]
        if v.size:
            q = np.quantile(v, QUANTILES)
            values[name] = {"n": int(v.size), "mean": _num(v.mean()), "min": _num(v.min()),
                            **{f"q{int(round(100 * p)):02d}": _num(x) for p, x in zip(QUANTILES, q)},
                            "max": _num(v.max())}
    out["values"] = values
    return out


def _bools(cell) -> list[str]:
    """The boolean variables of one grid cell (along ``sample`` only)."""
    return [k for k, v in cell.data_vars.items() if v.dtype == bool and v.dims == ("sample",)]


def grid_cells(ds):
    """(``at``: grid coordinates of the cell, the cell's dataset over ``sample``) for every grid cell,
    in C order of the grid axes (one cell, ``at = {}``, without axes)."""
    grid = [d for d in ds["status"].dims if d != "sample"]
    shape = [ds.sizes[d] for d in grid]
    for idx in np.ndindex(*shape):
        sel = dict(zip(grid, idx))
        at = {d: float(ds[d].values[i]) for d, i in sel.items()}
        yield at, (ds.isel(sel) if sel else ds)


def summarize(ds, design_json: dict, seed: int = 0, indices: tuple = ()) -> dict:
    """The summary of a sampled dataset (what ``DIR/summary.json`` holds): the design, and per grid
    cell its counts (:func:`cell_summary`) and, for a Saltelli design, the Sobol indices of each
    target (:func:`blfdsc_jax.study.sobol.design_indices`)."""
    from . import sobol

    use = counted(ds)
    grid = [d for d in ds["status"].dims if d != "sample"]
    out = {"title": ds.attrs.get("title", ""), "confidence": CONFIDENCE, "interval": INTERVAL,
           "design": design_json, "n": int(use.sum()),
           "counted": "the A and B points of the Saltelli design" if "sample_block" in ds.coords else "every sample",
           "axes": {d: [float(x) for x in ds[d].values] for d in grid}, "cells": []}
    names = list(design_json["params"])
    block = np.asarray(ds["sample_block"].values).astype(str) if "sample_block" in ds.coords else None
    for at, cell in grid_cells(ds):
        entry = {"at": at, **cell_summary(cell, use)}
        if indices:
            entry["indices"] = {t: sobol.design_indices(sobol.target_values(cell, t), block, names, seed)
                                for t in indices}
        out["cells"].append(entry)
    return out


def to_json(summary: dict) -> str:
    return json.dumps(summary, indent=1, allow_nan=False) + "\n"


def headline(cell: dict, metrics=("blf_held", "pitch_held")) -> str:
    """One line for a cell: P(ok) and the main metrics with their intervals, what was counted apart."""
    def p(name, e):
        if e["fraction"] is None:
            return f"{name} -"
        return f"{name} {e['fraction']:.4f} [{e['ci95'][0]:.4f}, {e['ci95'][1]:.4f}]"

    ok = cell["status"]["ok"]
    parts = [p("P(ok)", ok)] + [p(m, cell["metrics"][m]) for m in metrics if m in cell["metrics"]]
    apart = f"of {cell['decided']} decided runs; {cell['unresolved']} unresolved, {cell['invalid']} invalid"
    either = ok.get("ci95_unresolved_either_way")
    either = f"; P(ok) in [{either[0]:.4f}, {either[1]:.4f}] whichever way the unresolved went" if either else ""
    return ", ".join(parts) + f" ({apart}, of {cell['n']}{either})"
