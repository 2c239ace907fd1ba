"""The Monte-Carlo options of ``blfdsc sweep``: ``--sample NAME=DIST``, ``--samples N``,
``--sample-method``, ``--seed``, ``--indices`` (the study file's ``[sample]`` table from the
command line; :mod:`blfdsc_jax.study.sampling`).

Options override the study file as the grid options do: ``--sample NAME`` replaces the file's
distribution of NAME and takes NAME off the file's axes and ``[set]``; ``--axis NAME`` or
``--set NAME`` takes NAME off the file's sampled parameters; a name given both as ``--sample``
and as ``--axis`` or ``--set`` is refused.
"""

from __future__ import annotations

from .common import UsageError


def add_sample_args(s) -> None:
    from ..study.sampling import DEFAULT_N, DEFAULT_SEED, METHODS

    s.add_argument("--sample", action="append", metavar="NAME=DIST",
                   help="sample a parameter (repeatable): uniform:LO:HI, normal:MEAN:STD (or normal:MEAN:STD:LO:HI, "
                        "truncated to [LO, HI]) or loguniform:LO:HI; every grid cell runs the same points (an extra "
                        "'sample' dimension); writes DIR/summary.json with exact (Clopper-Pearson) intervals")
    s.add_argument("--samples", default=None, metavar="N",
                   help=f"points of the design (default: the study's, else {DEFAULT_N}; a power of 2 with sobol)")
    s.add_argument("--sample-method", default=None, metavar="|".join(METHODS),
                   help="the design: scrambled Sobol (default), Latin hypercube or independent random points")
    s.add_argument("--seed", default=None, metavar="S",
                   help=f"seed of the design (default: the study's, else {DEFAULT_SEED}); the same seed gives the "
                        "same points")
    s.add_argument("--indices", action="store_true",
                   help="run the Saltelli design instead (N (d + 2) points) and report first-order and total Sobol "
                        "indices of success and the main metrics with bootstrap intervals")


def apply_sample_args(st, args):
    """The study with the Monte-Carlo options of ``args`` applied (:class:`UsageError` for bad ones)."""
    from ..study.sampling import SampleError

    try:
        return _apply(st, args)
    except SampleError as e:
        raise UsageError(str(e)) from None


def _apply(st, args):
    from ..study import sampling as SM

    given = [args.sample, args.samples, args.sample_method, args.seed] + ([True] if args.indices else [])
    options = any(v is not None for v in given)
    if st.sample is None and not options:
        return st
    cli_grid = {item.split("=", 1)[0].strip() for item in [*(args.axis or ()), *(args.set or ())]
                if "=" in item}
    samples = {}
    for item in args.sample or ():
        if "=" not in item:
            raise UsageError(f"--sample takes NAME=DIST (e.g. plant_mass=uniform:0.4:0.55), got {item!r}")
        name, text = (t.strip() for t in item.split("=", 1))
        if name in cli_grid:
            raise UsageError(f"{name} is given both as --sample and as --axis or --set")
        if name in samples:
            raise UsageError(f"--sample {name} is given twice")
        samples[name] = SM.parse_distribution(name, text)
    sp = st.sample or SM.SampleSpec()
    params = {k: d for k, d in sp.params.items() if k not in cli_grid}  # --axis/--set NAME: not sampled
    params.update(samples)
    if not params and not options:
        if sp.params:  # each of the file's sampled parameters went onto the grid or was fixed: a grid study
            st.sample = None
        return st  # (a file's empty [sample.params] is refused with the study's other rules)
    if not params:
        first = next(f for f, v in (("--samples", args.samples), ("--sample-method", args.sample_method),
                                    ("--seed", args.seed), ("--indices", args.indices or None)) if v is not None)
        raise UsageError(f"{first}: the study samples no parameter (give --sample NAME=DIST or a [sample.params] "
                         "table)")
    sp.params = params
    if args.samples is not None:
        sp.n = SM.parse_n("samples", args.samples)
    if args.sample_method is not None:
        sp.method = SM.parse_method("sample-method", args.sample_method)
    if args.seed is not None:
        sp.seed = SM.parse_seed("seed", args.seed)
    if args.indices:
        sp.indices = sp.indices or SM.DEFAULT_TARGETS
    st.sample = sp
    st.axes = [a for a in st.axes if a.name not in samples]  # --sample NAME: off the file's grid
    st.sets = {k: v for k, v in st.sets.items() if k not in samples}
    return st


def opening(st) -> str:
    """The sweep's opening line's description of the design."""
    from ..study.sampling import describe

    return describe(st.sample)


def add_plot_kind(p) -> None:
    from ..study.mc_plots import KINDS

    p.add_argument("--kind", default=None, choices=KINDS,
                   help="a sampled study's figure instead of a heatmap: scatter (--x, --y sampled parameters, "
                        "coloured by status; one of them: against --metric), ecdf or hist (of --metric), sobol (the "
                        "Sobol indices of --metric or success), probability (P(ok), P(blf_held), P(pitch_held) per "
                        "grid cell); --at picks the grid cell")


def plot_sampled(args, ds, path: str, at: dict, write_figure) -> int:
    """``blfdsc plot RESULTS --kind K``: one figure of a sampled study (:mod:`blfdsc_jax.study.mc_plots`)
    at the grid cell ``at`` (the parsed ``--at``), written with plot's ``write_figure``."""
    import os

    from ..study import mc_plots as M
    from ..study.views import PlotError

    if not M.is_sampled(ds):
        raise UsageError(f"--kind {args.kind}: {path!r} holds a grid's results, not a sampled study's (no 'sample' "
                         "dimension); leave out --kind to draw a heatmap")
    if args.reduce is not None:
        raise UsageError(f"--reduce: does not apply to --kind {args.kind} (it draws the samples themselves)")
    kind, metric = args.kind, args.metric
    names = M.sampled_names(ds)
    x = y = None
    prefix = ds.attrs.get("title", "")
    if kind == "scatter":
        x = args.x or names[0]
        y = args.y if args.y is not None else (names[1] if len(names) > 1 and args.x is None and metric is None
                                              else None)
        name = f"scatter_{y}_vs_{x}" if y else f"scatter_{metric or 'rms_position_error'}_vs_{x}"

        def draw(out):
            M.scatter(ds, x, y, out, at, metric=metric or "rms_position_error", title_prefix=prefix)
    else:
        for flag in ("x", "y"):
            if getattr(args, flag) is not None:
                raise UsageError(f"--{flag}: does not apply to --kind {kind}")
        if kind in ("ecdf", "hist"):
            if metric is None:
                raise UsageError(f"--kind {kind}: give the metric (--metric NAME)")
            name = f"{kind}_{metric}"

            def draw(out):
                M.distribution(ds, metric, out, kind, title_prefix=prefix)
        elif kind == "sobol":
            metric = metric or "success"
            name = f"sobol_{metric}"

            def draw(out):
                M.sobol_bars(ds, metric, out, at, title_prefix=prefix)
        else:
            name = "probability"

            def draw(out):
                M.probability_plot(ds, out, title_prefix=prefix)
    name += "".join(f"_at_{k}={v:g}" for k, v in at.items()) + ".png"
    out = args.out or os.path.join(os.path.dirname(path), "plots", name)
    try:  # every rule before anything is written
        M.check_request(ds, kind, x if kind == "scatter" else None, y if kind == "scatter" else None,
                        metric or ("rms_position_error" if kind == "scatter" else None), at)
    except PlotError as e:
        raise UsageError(str(e)) from None
    write_figure(args, out, draw)
    return 0
