"""Figures of a sampled study (:mod:`.sampling`): what ``blfdsc sweep`` draws into ``DIR/plots/``
and ``blfdsc plot --kind scatter|ecdf|hist|sobol|probability`` redraws.

* **scatter**: two sampled parameters, each point coloured by its run's status; numerically
  unresolved points are drawn as black crosses and invalid configurations as small grey dots, each
  with its own legend entry and count (neither is a controller verdict).  With one sampled
  parameter: the parameter against a metric.
* **ecdf** / **hist**: the empirical distribution of a metric over the decided runs (one curve per
  grid cell), the undecided ones counted in the legend.
* **sobol**: first-order and total Sobol indices of a target with their bootstrap intervals
  (a Saltelli design, ``indices = true``).
* **probability**: P(ok), P(blf_held), P(pitch_held) with their Clopper-Pearson intervals along one
  grid axis, or P(ok) over two (annotated with the interval).

Every title says what was run (the design, its size n, the grid cell) and ends with the run's
settings (:func:`blfdsc_jax.study.canvas.footer`).  A grid study also gets the maps of its grid
axes in ``heatmaps/`` (:func:`study_figures`), the samples reduced (booleans to the fraction holding).
"""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..sim.config import STATUS  # noqa: E402
from . import canvas  # noqa: E402
from . import probability as PR  # noqa: E402
from .heatmaps import STATUS_COLORS  # noqa: E402
from .montecarlo import load_summary  # noqa: E402
from .views import PlotError  # noqa: E402

KINDS = ("scatter", "ecdf", "hist", "sobol", "probability")
ECDF_METRICS = ("rms_position_error", "barrier_ratio", "max_abs_pitch")
"""The metrics a sampled sweep draws the distribution of."""
MAX_CELL_FIGURES = 4
"""A grid study draws its per-cell figures (scatter, Sobol bars) for at most this many grid cells
(``blfdsc plot --at`` draws any other); the ECDF draws one curve per cell up to :data:`MAX_CURVES`."""
MAX_CURVES = 8
UNRESOLVED_MARK = dict(marker="x", s=22, c="k", linewidths=1.0)
INVALID_MARK = dict(marker=".", s=10, c="#9e9e9e")
STATUS_EDGE = {"ok": "none"}


def sampled_names(ds) -> list[str]:
    """The sampled parameters of a dataset (coordinates along ``sample``, in the design's order)."""
    import json

    return list(json.loads(ds.attrs.get("sample_distributions", "{}")))


def is_sampled(ds) -> bool:
    return "sample" in ds.dims and "sample_distributions" in ds.attrs


def grid_axes(ds) -> list[str]:
    return [d for d in ds["status"].dims if d != "sample"]


def check_request(ds, kind: str, x: str | None, y: str | None, metric: str | None, at: dict | None) -> None:
    """Every rule of a ``blfdsc plot --kind`` request (:class:`PlotError`, naming the flag), before
    anything is drawn or written."""
    names = sampled_names(ds)
    if kind == "scatter":
        for flag, v in (("--x", x), ("--y", y)):
            if v is not None and v not in names:
                raise PlotError(f"{flag}: {v!r} is not a sampled parameter of the results ({', '.join(names)})")
        if x == y:
            raise PlotError(f"--y: must be another sampled parameter than --x ({x!r})")
        if y is None:
            _number_metric(ds, metric)
        _cell(ds, at)
    elif kind in ("ecdf", "hist"):
        _number_metric(ds, metric)
    elif kind == "sobol":
        _indices_cells(ds, metric)
        _cell(ds, at)
    elif kind == "probability":
        if at:
            raise PlotError("--at: does not apply to --kind probability (it draws every grid cell)")
        if not 1 <= len(grid_axes(ds)) <= 2:
            raise PlotError(f"--kind probability: draws one or two grid axes; the results have {len(grid_axes(ds))}")


def _indices_cells(ds, target: str) -> list:
    """The summary's cells, which must hold Sobol indices of ``target``."""
    summary = load_summary(ds)
    cells = summary["cells"] if summary else []
    if not cells or "indices" not in cells[0]:
        raise PlotError("--kind sobol: the results hold no Sobol indices (run the study with indices = true)")
    if target not in cells[0]["indices"]:
        raise PlotError(f"--metric: no Sobol indices of {target!r}; the results have {', '.join(cells[0]['indices'])}")
    return cells


def _number_metric(ds, metric: str) -> None:
    if metric not in ds.data_vars or ds[metric].dims != ds["status"].dims or ds[metric].dtype.kind not in "fiub":
        raise PlotError(f"--metric: {metric!r} is not a number metric of the results (one value per run)")


def _cell(ds, at: dict | None):
    """The cell ``at`` (nearest grid values; every grid axis must be given unless it has one value)
    and its text for a title."""
    grid = grid_axes(ds)
    at = dict(at or {})
    for d in grid:
        if d not in at:
            if ds.sizes[d] == 1:
                at[d] = float(ds[d].values[0])
            else:
                raise PlotError(f"--at: give every grid axis ({', '.join(grid)}) a value; {d!r} has none")
    for k in at:
        if k not in grid:
            raise PlotError(f"--at: {k!r} is not a grid axis of the results ({', '.join(grid) or 'none'})")
    cell = ds.sel(at, method="nearest") if at else ds
    text = ", ".join(f"{k} = {float(cell[k]):.4g}" for k in at)
    return cell, text


def _design_text(ds, n: int) -> str:
    return f"{ds.attrs.get('sample_description', 'sampled')}; n = {n}"


def _counted(ds) -> np.ndarray:
    return PR.counted(ds)


def scatter(ds, x: str, y: str | None, path: str, at: dict | None = None, metric: str = "rms_position_error",
            title_prefix: str = "", write=None) -> str:
    """Points of two sampled parameters (or one against ``metric``) coloured by status, at one grid cell."""
    names = sampled_names(ds)
    for flag, v in (("--x", x), ("--y", y)):
        if v is not None and v not in names:
            raise PlotError(f"{flag}: {v!r} is not a sampled parameter of the results ({', '.join(names)})")
    cell, where = _cell(ds, at)
    use = _counted(ds)
    xs = np.asarray(cell[x].values, float)[use]
    status = np.asarray(cell["status"].values)[use]
    if y is None:
        _number_metric(ds, metric)
        ys, ylabel = np.asarray(cell[metric].values, float)[use], metric
    else:
        ys, ylabel = np.asarray(cell[y].values, float)[use], canvas.label(y)
    fig, ax = plt.subplots(figsize=(7.8, 5.6))
    handles = []
    for code, name in enumerate(STATUS):
        m = status == code
        if not m.any():
            continue
        if name == "numerically_unresolved":
            h = ax.scatter(xs[m], ys[m], **UNRESOLVED_MARK, zorder=4)
        elif name == "invalid_config":
            h = ax.scatter(xs[m], ys[m], **INVALID_MARK, zorder=2)
        else:
            h = ax.scatter(xs[m], ys[m], s=14, c=STATUS_COLORS[name], edgecolors="k" if name != "ok" else "none",
                           linewidths=0.4, zorder=3)
        h.set_label(f"{name.replace('_', ' ')}: {int(m.sum())}")
        handles.append(h)
    ax.set_xlabel(canvas.label(x))
    ax.set_ylabel(ylabel)
    if y is None and np.all(ys[np.isfinite(ys)] > 0) and np.isfinite(ys).any():
        fin = ys[np.isfinite(ys)]
        if fin.max() > 100 * fin.min():
            ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=3, fontsize=8, frameon=False)
    what = f"status over {x} and {y}" if y else f"{metric} against {x}, coloured by status"
    title = (title_prefix + ": " if title_prefix else "") + what + f"\n{_design_text(ds, int(use.sum()))}" \
        + (f"; at {where}" if where else "")
    return canvas.save(fig, ax, ds, path, title, write)


def distribution(ds, metric: str, path: str, kind: str = "ecdf", title_prefix: str = "", write=None) -> str:
    """The ECDF (or histogram) of ``metric`` over the decided runs, one curve per grid cell."""
    _number_metric(ds, metric)
    use = _counted(ds)
    cells = list(PR.grid_cells(ds))
    fig, ax = plt.subplots(figsize=(7.8, 5.0))
    allv = []
    for i, (at, cell) in enumerate(cells[:MAX_CURVES]):
        status = np.asarray(cell["status"].values)[use]
        decided = (status != STATUS.index("invalid_config")) & (status != STATUS.index("numerically_unresolved"))
        v = np.asarray(cell[metric].values, float)[use]
        v = np.sort(v[decided & np.isfinite(v)])
        allv.append(v)
        n_un = int((status == STATUS.index("numerically_unresolved")).sum())
        n_inv = int((status == STATUS.index("invalid_config")).sum())
        lab = (", ".join(f"{k} = {x:.4g}" for k, x in at.items()) + ": " if at else "") + \
            f"{v.size} of {status.size} runs" + (f" ({n_un} unresolved, {n_inv} invalid: left out)" if n_un or n_inv
                                                else "")
        if kind == "ecdf":
            ax.step(np.concatenate([v[:1], v]), np.arange(v.size + 1) / max(v.size, 1), where="post", color=f"C{i}",
                    label=lab)
        else:
            ax.hist(v, bins=min(60, max(10, int(np.sqrt(max(v.size, 1))))), histtype="step", color=f"C{i}", label=lab)
    fin = np.concatenate(allv) if allv else np.array([])
    if fin.size and np.all(fin > 0) and fin.max() > 100 * fin.min():
        ax.set_xscale("log")
    info = ds[metric].attrs
    ax.set_xlabel(info.get("long_name", metric) + (f" ({info['units']})" if info.get("units", "1") != "1" else ""))
    ax.set_ylabel("fraction of decided runs <= value" if kind == "ecdf" else "runs")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=1, fontsize=8, frameon=False)
    more = f" (first {MAX_CURVES} of {len(cells)} grid cells)" if len(cells) > MAX_CURVES else ""
    title = (title_prefix + ": " if title_prefix else "") + \
        f"{'empirical CDF' if kind == 'ecdf' else 'histogram'} of {metric}{more}\n{_design_text(ds, int(use.sum()))}"
    return canvas.save(fig, ax, ds, path, title, write)


def sobol_bars(ds, target: str, path: str, at: dict | None = None, title_prefix: str = "", write=None) -> str:
    """First-order and total Sobol indices of ``target`` at one grid cell, with their 95 % bootstrap intervals."""
    cells = _indices_cells(ds, target)
    _, where = _cell(ds, at)
    entry = _summary_cell(ds, cells, at)
    res = entry["indices"][target]
    names = sampled_names(ds)
    fig, ax = plt.subplots(figsize=(7.8, 4.8))
    x = np.arange(len(names))
    for k, (key, lab, off) in enumerate((("first_order", "first order $S_i$", -0.2),
                                          ("total_order", r"total $S_{T,i}$", 0.2))):
        vals = np.array([res[key][nm]["value"] if res[key][nm]["value"] is not None else np.nan for nm in names])
        ci = np.array([[np.nan, np.nan] if res[key][nm]["ci95"] is None else
                       [np.nan if c is None else c for c in res[key][nm]["ci95"]] for nm in names])
        err = np.abs(np.stack([vals - ci[:, 0], ci[:, 1] - vals]))
        ax.bar(x + off, np.nan_to_num(vals), width=0.38, color=f"C{k}", label=lab)
        ax.errorbar(x + off, vals, yerr=np.nan_to_num(err), fmt="none", ecolor="k", capsize=3, lw=1)
    ax.axhline(0, color="k", lw=0.8)
    ax.set_xticks(x)
    ax.set_xticklabels(names, rotation=20)
    ax.set_ylabel("Sobol index (share of the variance)")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    note = f"; {res['note']}" if res.get("note") else ""
    drop = (f", {res['dropped']} row{'s' if res['dropped'] != 1 else ''} dropped (an undecided run or no value)"
            if res["dropped"] else "")
    title = (title_prefix + ": " if title_prefix else "") + \
        f"Sobol indices of {target} with 95 % bootstrap (BCa) intervals\n" \
        f"{ds.attrs.get('sample_description', '')}; {res['n_used']} rows used{drop}{note}" + \
        (f"; at {where}" if where else "")
    return canvas.save(fig, ax, ds, path, title, write)


def _summary_cell(ds, cells, at):
    """The summary entry of the grid cell nearest ``at``."""
    if not grid_axes(ds):
        return cells[0]
    cell, _ = _cell(ds, at)
    want = {d: float(cell[d]) for d in grid_axes(ds)}
    return next(c for c in cells if all(abs(c["at"][d] - v) <= 1e-12 * max(1.0, abs(v)) for d, v in want.items()))


def probability_plot(ds, path: str, title_prefix: str = "", write=None) -> str:
    """P(ok), P(blf_held), P(pitch_held) with their intervals along one grid axis; P(ok) over two."""
    summary = load_summary(ds)
    grid = grid_axes(ds)
    if not 1 <= len(grid) <= 2:
        raise PlotError(f"--kind probability: draws one or two grid axes; the results have {len(grid)}")
    cells = summary["cells"]
    n = summary["n"]
    if len(grid) == 1:
        xs = np.asarray(ds[grid[0]].values, float)
        fig, ax = plt.subplots(figsize=(7.8, 4.6))
        pos, edges = canvas.set_axis(ax, "x", grid[0], xs)
        for k, (key, where) in enumerate((("ok", "status"), ("blf_held", "metrics"), ("pitch_held", "metrics"))):
            e = [c[where].get(key) for c in cells]
            if any(x is None for x in e):
                continue
            f = np.array([np.nan if x["fraction"] is None else x["fraction"] for x in e])
            lo = np.array([np.nan if x["ci95"] is None else x["ci95"][0] for x in e])
            hi = np.array([np.nan if x["ci95"] is None else x["ci95"][1] for x in e])
            ax.errorbar(pos + (k - 1) * 0.08 * (edges[1] - edges[0]), f, yerr=np.stack([f - lo, hi - f]), fmt="o-",
                        capsize=3, color=f"C{k}", label=f"P({key})")
        ax.set_ylim(-0.03, 1.03)
        ax.set_ylabel("probability (over the decided runs)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    else:
        ys, xs = (np.asarray(ds[d].values, float) for d in grid)
        fig, ax = plt.subplots(figsize=(7.8, 5.6))
        xp, xe = canvas.set_axis(ax, "x", grid[1], xs)
        yp, ye = canvas.set_axis(ax, "y", grid[0], ys)
        vals = np.full((len(ys), len(xs)), np.nan)
        for i, c in enumerate(cells):  # C order: grid[0] outer
            j, k = divmod(i, len(xs))
            e = c["status"]["ok"]
            vals[j, k] = np.nan if e["fraction"] is None else e["fraction"]
            if e["fraction"] is not None and len(xs) * len(ys) <= 64:
                ax.text(xp[k], yp[j], f"{e['fraction']:.2f}\n[{e['ci95'][0]:.2f}, {e['ci95'][1]:.2f}]", ha="center",
                        va="center", fontsize=7)
        m = ax.pcolormesh(xe, ye, np.ma.masked_invalid(vals), cmap="RdYlGn", vmin=0, vmax=1, edgecolors="face")
        fig.colorbar(m, ax=ax).set_label("P(ok) over the decided runs", fontsize=8)
    title = (title_prefix + ": " if title_prefix else "") + \
        "probability of each outcome per grid cell, Clopper-Pearson 95 % intervals" + \
        f"\n{ds.attrs.get('sample_description', '')}; n = {n} per cell"
    return canvas.save(fig, ax, ds, path, title, write)


def study_figures(ds, out_dir: str, study=None, write=None) -> list[str]:
    """A sampled sweep's figures: in ``plots/`` the scatter of the first two sampled parameters, the
    ECDFs of :data:`ECDF_METRICS`, the Sobol bars of each target and, with grid axes, the probability
    plot; in ``heatmaps/`` the maps of the grid axes with the samples reduced (the study's
    ``[[heatmap]]`` entries, else, over two or more grid axes, blf_held and pitch_held as fractions
    and the worst status)."""
    prefix = study.label if study is not None else ds.attrs.get("title", "")
    plots = os.path.join(out_dir, "plots")
    names = sampled_names(ds)
    grid = grid_axes(ds)
    cells = [at for at, _ in PR.grid_cells(ds)]
    per_cell = cells if len(cells) <= MAX_CELL_FIGURES else []
    paths = []

    def tag(at):
        return "".join(f"_at_{k}={v:g}" for k, v in at.items()) if len(cells) > 1 else ""

    for at in per_cell:
        if len(names) >= 2:
            paths.append(scatter(ds, names[0], names[1], os.path.join(plots, f"scatter_{names[1]}_vs_{names[0]}"
                                                                      f"{tag(at)}.png"), at, title_prefix=prefix,
                                 write=write))
        else:
            paths.append(scatter(ds, names[0], None, os.path.join(plots, f"scatter_rms_position_error_vs_{names[0]}"
                                                                  f"{tag(at)}.png"), at, title_prefix=prefix,
                                 write=write))
    for metric in ECDF_METRICS:
        paths.append(distribution(ds, metric, os.path.join(plots, f"ecdf_{metric}.png"), "ecdf", prefix, write))
    summary = load_summary(ds)
    if summary and summary["cells"] and "indices" in summary["cells"][0]:
        for at in per_cell:
            for target in summary["cells"][0]["indices"]:
                paths.append(sobol_bars(ds, target, os.path.join(plots, f"sobol_{target}{tag(at)}.png"), at, prefix,
                                        write))
    if 1 <= len(grid) <= 2:
        paths.append(probability_plot(ds, os.path.join(plots, "probability.png"), prefix, write))
    if len(grid) >= 2 or (grid and study is not None and study.heatmaps):  # one axis: probability.png shows it
        paths += _grid_maps(ds, os.path.join(out_dir, "heatmaps"), study, prefix, write)
    return paths


def _grid_maps(ds, out_dir, study, prefix, write) -> list[str]:
    from . import heatmaps as H
    from .views import check_view, dataset_kind, study_plots

    ds = ds.isel(sample=np.nonzero(PR.counted(ds))[0])  # a Saltelli design's A and B points, as the summary
    axes = {d: ds[d].values for d in ds["status"].dims}
    kind_of = dataset_kind(ds)
    if study is not None and study.heatmaps:
        plots = study_plots(study.heatmaps, axes, kind_of)
    else:
        grid = grid_axes(ds)
        x, y = grid[0], grid[1] if len(grid) > 1 else None
        plots = []
        for metric, reduce in (("blf_held", "mean"), ("pitch_held", "mean"), ("status", None)):
            view = check_view(metric, x, y, {}, reduce, axes, kind_of)
            plots.append((f"{metric}{'_' + reduce if reduce else ''}.png", view))
    paths = []
    for name, plot in plots:
        path = os.path.join(out_dir, name)
        if isinstance(plot, H.Largest):
            from .largest import largest_heatmap

            paths.append(largest_heatmap(ds, plot, path, title_prefix=prefix, write=write))
        else:
            paths.append(H.heatmap(ds, plot, path, title_prefix=prefix, write=write))
    return paths
