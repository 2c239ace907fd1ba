"""``blfdsc sweep``: a study file and/or axes → a resumable sweep, its dataset and heatmaps."""

from __future__ import annotations

import contextlib
import os
import sys

from .common import UsageError, make_out_dir, parse_number, parse_sets, parse_time, step_args, step_options

DEFAULT_STUDY = os.path.join("studies", "default.toml")


def add_parser(sub):
    s = sub.add_parser("sweep", help="N-D gain-condition sweep: dataset + heatmaps")
    s.add_argument("study", nargs="?", default=None, metavar="STUDY.toml",
                   help=f"study file (default {DEFAULT_STUDY} when no --axis is given)")
    study_args(s, "sweep")
    s.add_argument("--sensitivity", action="append", metavar="NAME",
                   help="also compute d(metric)/d(NAME) of every smooth metric into the dataset as d_<metric>_d_<NAME> "
                        "(repeatable; replaces the study's sensitivities; one device; the docs: Sensitivities)")
    from .sampling import add_sample_args

    add_sample_args(s)  # --sample, --samples, --sample-method, --seed, --indices


def study_args(s, what: str) -> None:
    """The options a sweep and a frontier share: the grid, the parameters, the run, the devices."""
    s.add_argument("--out", default=None, metavar="DIR", help="output directory (default out/<study name>)")
    s.add_argument("--axis", action="append", metavar="NAME=SPEC",
                   help="grid axis: a:b:n (n points, ends included), log:a:b:n, or v1,v2,... (sorted ascending; "
                        "repeatable)")
    s.add_argument("--set", action="append", metavar="NAME=VALUE", help="fix a parameter (repeatable)")
    s.add_argument("--preset", default=None, help="parameter preset (default: the study's, else paper)")
    s.add_argument("--reference", default=None, metavar="NAME",
                   help="reference trajectory (blfdsc list references; default: the study's, else involute)")
    s.add_argument("--horizon", default=None, metavar="T", help="simulated time per cell in s (default: the study's, else 10)")
    step_args(s, "the study's, else rk4")
    s.add_argument("--dtype", default=None, metavar="float64|float32",
                   help="floating precision of the whole rollout (default: the study's, else float64)")
    s.add_argument("--chunk", default=None, metavar="N", help="lanes per compiled call (default 1024)")
    s.add_argument("--devices", default="auto", metavar="N|auto",
                   help="devices to split each chunk over (default auto: every GPU, or one CPU device per core)")
    s.add_argument("--cluster", default=None, metavar="SPEC",
                   help=f"run the chunks as tasks of a Dask cluster: local:N (N worker processes here), tcp://HOST:PORT "
                        f"or a scheduler file (scheduler.json); this process writes the {what} (the docs: Scale-out)")
    s.add_argument("--force", action="store_true",
                   help=f"replace an output directory holding another {what} (removes only the files the {what} "
                        "recorded in its manifest.json and nobody changed since; a directory holding anything else, "
                        "blfdsc plot's figures included, is refused)")
    s.add_argument("--quiet", action="store_true", help="no progress output")


def parse_devices(text: str):
    """``auto`` or a positive integer (the --devices option)."""
    if text == "auto":
        return "auto"
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1 or str(n) != text.strip():
        raise UsageError(f"devices must be a positive integer or 'auto', got {text!r}")
    return n


def setup_devices(args):
    """Before JAX runs anything: one CPU device per core (or --devices N).  Returns the device count
    to split chunks over (None: every local device)."""
    from ..sim.devices import use_cpu_devices

    want = parse_devices(args.devices)
    check_cluster_args(args)
    use_cpu_devices(want)
    if want == "auto":
        return None
    _check_cpu_count(want)
    return want


def check_cluster_args(args) -> None:
    """``--cluster``: its spec's form (before anything runs), and no ``--devices`` beside it."""
    if args.cluster is None:
        return
    from ..study import cluster as C, spec as S

    try:
        C.parse_spec(args.cluster)
    except S.StudyError as e:
        raise UsageError(str(e)) from None
    if args.devices != "auto":
        raise UsageError("--devices applies to a run in this process; with --cluster each worker splits its chunks over "
                         "the cores it is given")


@contextlib.contextmanager
def cluster_session(args, dtype: str):
    """The cluster of ``--cluster`` (a :class:`blfdsc_jax.study.cluster.Pool`, None without it),
    started or joined here, its workers asked what they compute ``dtype`` with (they must run this
    blfdsc), and closed at the end; its failures are one line."""
    from ..study import cluster as C, spec as S

    try:
        pool = C.open_pool(args.cluster)
    except S.StudyError as e:
        raise UsageError(str(e)) from None
    try:
        if pool is not None:
            pool.identity(dtype)
        yield pool
    finally:
        if pool is not None:
            pool.close()


def where_text(pool, n_devices) -> str:
    """What the chunks run on, for the opening line."""
    return pool.describe() if pool is not None else device_text(n_devices)


def _check_cpu_count(n: int) -> None:
    """An explicit CPU device count must fit the cores (JAX would create more host devices than
    cores, and they would only take turns)."""
    import jax

    from ..sim.devices import cpu_cores

    if jax.default_backend() == "cpu" and n > cpu_cores():
        raise UsageError(f"devices: {n} requested, but this process may run on {cpu_cores()} CPU core(s), one "
                         f"host device each: use --devices {cpu_cores()} or auto")


def device_text(n):
    from ..sim.devices import lane_devices

    devs = lane_devices(n)
    kind = getattr(devs[0], "device_kind", devs[0].platform)
    return f"{len(devs)} {devs[0].platform} device{'s' if len(devs) > 1 else ''} ({kind})"


def build_study(args, default_study: str | None = DEFAULT_STUDY):
    """The study of a ``sweep``/``frontier`` command line: the study file (or the default one) with
    the options applied."""
    from ..study import spec as S

    axes = []
    for item in args.axis or ():
        if "=" not in item:
            raise UsageError(f"--axis takes NAME=SPEC, got {item!r}")
        name, spec = item.split("=", 1)
        axes.append(S.parse_axis(name.strip(), spec.strip()))
    sets = parse_sets(args.set)
    path = args.study
    if path is None and not axes and default_study is not None:
        path = default_study
        if not os.path.exists(path):
            raise UsageError(f"no study given and {default_study} not found (run from the repository root)")
    st = S.load_study(path) if path else S.Study(name="cli")
    if args.preset is not None:
        st.preset = args.preset
        from ..model import params as P

        if st.preset not in P.PRESETS:
            raise UsageError(f"preset must be one of {', '.join(P.PRESETS)}, got {st.preset!r}")
    horizon = parse_time("horizon", args.horizon, None) if args.horizon is not None else None
    chunk = None
    if args.chunk is not None:
        c = parse_number("chunk", args.chunk)
        if c != int(c) or c < 1:
            raise UsageError(f"chunk must be a positive integer, got {args.chunk!r}")
        chunk = int(c)
    return S.apply_overrides(st, axes=axes, sets=sets, reference=args.reference, horizon=horizon, chunk=chunk,
                             dtype=args.dtype, sensitivities=getattr(args, "sensitivity", None), **step_options(args))


def run(args) -> int:
    from ..study import engine as E, spec as S

    from ..study.outdir import CLI

    n_devices = setup_devices(args)
    report, out = E.RunReport(), None
    stack = contextlib.ExitStack()  # the cluster, closed when the run ends however it ends
    try:
        from .sampling import apply_sample_args

        # --sample alone is a study of its own, not studies/default.toml's grid with samples
        st = apply_sample_args(build_study(args, None if args.sample else DEFAULT_STUDY), args)
        plan = E.plan_study(st)  # every check (also: some cell is valid) before anything is printed or written
        out = args.out or os.path.join("out", st.name)
        pool = stack.enter_context(cluster_session(args, st.dtype))  # joined and asked before anything is written
        make_out_dir(out)  # before anything runs or is printed
        claimed = E.claim_out_dir(st, out, args.force, CLI)  # so is a directory refused
        if not args.quiet:
            chunk = min(claimed.chunk, st.n_cells)
            dims = [f"{a.name}[{len(a.values)}]" for a in st.axes] + ([f"sample[{st.sample.size}]"] if st.sample else [])
            print(f"sweep {st.name}: {st.n_cells} {'runs' if st.sample else 'cells'} ({' x '.join(dims) or 'one cell'}), "
                  f"{st.horizon:g} s at {st.dt_text}, {st.dtype}, chunks of {chunk} lanes "
                  f"on {where_text(pool, n_devices)} -> {out}",
                  file=sys.stderr, flush=True)
            for a in st.axes:
                if a.note:
                    print(f"note: {a.note}", file=sys.stderr)
            if st.sample is not None:
                from .sampling import opening

                print(f"sample: {opening(st)}", file=sys.stderr)
        ds = E.run_study(st, out, progress=not args.quiet, devices=None if pool else n_devices, cluster=pool,
                         plan=plan, report=report, claimed=claimed, options=CLI)
    except S.StudyError as e:
        raise UsageError(str(e)) from None
    except KeyboardInterrupt:
        if out is None:
            raise
        done = report.reused + report.computed
        print(f"blfdsc: interrupted; the {done} finished chunk(s) of {report.chunks} in {os.path.join(out, 'chunks')} "
              "are kept: run the same command again to resume", file=sys.stderr)
        return 130
    finally:
        stack.close()
    print("\n".join(summary(ds, st, out, report)))
    return 0


def summary(ds, st, out: str, report) -> list[str]:
    """The closing lines: what was written, cells per status, invalid cells per rule, chunks reused
    and recomputed."""
    import numpy as np

    from ..sim.config import STATUS

    results = os.path.join(out, "results.nc")
    lines = [f"wrote {results} and the heatmaps in {os.path.join(out, 'heatmaps')}/" if st.axes else
             f"wrote {results} (one cell and no axes: no heatmaps)"]
    if st.sample is not None:  # a sampled study: summary.json, its figures, the probabilities
        from ..study.montecarlo import closing_lines

        maps = len(st.axes) >= 2 or (st.axes and st.heatmaps)  # what study.mc_plots draws into heatmaps/
        lines[0] = (f"wrote {results}, {os.path.join(out, 'summary.json')} and the figures in "
                    f"{os.path.join(out, 'plots')}/" + (f" and {os.path.join(out, 'heatmaps')}/" if maps else ""))
        lines += closing_lines(ds, out)
    status = np.asarray(ds["status"].values)
    lines.append("cells: " + ", ".join(f"{name} {int((status == i).sum())}" for i, name in enumerate(STATUS)
                                       if (status == i).any()))
    reasons = np.asarray(ds["invalid_reason"].values).astype(str).ravel()
    rules, counts = np.unique(reasons[reasons != ""], return_counts=True)
    if len(rules):
        lines.append(f"invalid cells: {int(counts.sum())} of {reasons.size} ("
                     + "; ".join(f"{r}: {c}" for r, c in zip(rules, counts)) + ")")
    if report.rejected or report.reused:
        lines.append(f"chunks: {report.computed} computed ({len(report.rejected)} of them recomputed: damaged, "
                     f"unreadable or from other code), {report.reused} reused")
    if report.seconds:
        lines.append("time: " + ", ".join(f"{k} {v:.2f} s" for k, v in report.seconds.items())
                     + " (chunks: the first one computed includes the compile, or its load from the cache)")
    return lines
