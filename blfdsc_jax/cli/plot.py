"""``blfdsc plot``: redraw a heatmap from saved sweep results, or a frontier's picture (no simulation).

What it reads is told by the file, not its name: a NetCDF-3 file holding a sweep's results
(``results.nc``) or a frontier (``frontier.nc``), or the output directory holding one; anything
else is one line saying what the file is.  The figure's format is its extension's (PNG, PDF, SVG).
"""

from __future__ import annotations

import contextlib
import json
import os

from .common import UsageError, parse_number

ACCEPTS = ("plot draws a sweep's results.nc (or its output directory) or a frontier's frontier.nc (or its output "
           "directory)")
VIEW_OPTIONS = (("--x", "x"), ("--y", "y"), ("--metric", "metric"), ("--at", "at"), ("--reduce", "reduce"))


def add_parser(sub):
    p = sub.add_parser("plot", help="redraw a heatmap from saved sweep results, or a frontier's picture (no simulation)")
    p.add_argument("results", metavar="RESULTS",
                   help="results.nc or the sweep's output directory; or frontier.nc or the frontier's output directory "
                        "(its picture over one or two other axes: where the outcome holds, every crossing marked; "
                        "no --x/--y/--metric/--at/--reduce)")
    p.add_argument("--x", default=None, metavar="AXIS", help="study axis on the horizontal axis (required for results)")
    p.add_argument("--y", default=None, metavar="AXIS",
                   help="study axis on the vertical axis (leave out: a line, or a strip for booleans and status, "
                        "along --x)")
    p.add_argument("--metric", default=None, metavar="M",
                   help="variable of the results to colour the cells by (blfdsc list metrics; also status); "
                        "one component of a final-state vector as NAME[C], e.g. final_zeta[z] or final_eta[theta] "
                        "(required for results)")
    p.add_argument("--at", action="append", metavar="NAME=VALUE", help="fix another axis (nearest value)")
    p.add_argument("--reduce", default=None, metavar="R",
                   help="how to reduce the axes that are neither shown nor fixed: all or any (booleans), mean, min "
                        "or max (numbers and booleans), worst (status; the default for it); default per metric: "
                        "all for booleans, min for margins, max for errors")
    p.add_argument("--out", default=None, metavar="FILE",
                   help="output figure: PNG, PDF or SVG by its extension (default: a PNG beside the results, in the "
                        "sweep's heatmaps/ or the frontier's plots/)")
    from .sampling import add_plot_kind

    add_plot_kind(p)  # --kind scatter|ecdf|hist|sobol|probability: a sampled study's figures


def run(args) -> int:
    from ..study import views

    if args.out is not None and views.figure_format(args.out) is None:
        raise UsageError(f"--out: {args.out!r} must end in .png, .pdf or .svg (the figure's format)")
    kind, ds, path = load(args.results)
    if kind == "frontier":
        return _frontier(args, ds, path)
    at = {}
    for item in args.at or ():
        if "=" not in item:
            raise UsageError(f"--at takes NAME=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        at[k.strip()] = parse_number(k.strip(), v)
    if getattr(args, "kind", None):  # a sampled study's figure (cli.sampling)
        from .sampling import plot_sampled

        return plot_sampled(args, ds, path, at, _write)
    missing = [flag for flag, key in VIEW_OPTIONS if key in ("x", "metric") and getattr(args, key) is None]
    if missing:
        raise UsageError(f"the following arguments are required: {', '.join(missing)}")
    axes = {d: ds[d].values for d in ds["status"].dims}
    try:  # every rule before anything is written
        view = views.check_view(args.metric, args.x, args.y, at, args.reduce, axes, views.dataset_kind(ds))
    except views.PlotError as e:
        raise UsageError(str(e)) from None
    out = args.out or os.path.join(os.path.dirname(path), "heatmaps", views.filename(view))

    def draw(out):
        from ..study import heatmaps as H  # matplotlib only when drawing

        H.heatmap(ds, view, out, title_prefix=ds.attrs.get("title", ""))

    _write(args, out, draw)
    return 0


def _frontier(args, ds, path) -> int:
    given = [flag for flag, key in VIEW_OPTIONS if getattr(args, key)]
    if given:
        raise UsageError(f"{given[0]}: {path!r} is a frontier, and a frontier's plot shows its own axes (where the "
                         f"outcome changes along {ds.attrs.get('along')} over the others): leave out "
                         f"{', '.join(f for f, _ in VIEW_OPTIONS)}")
    n_axes = len(ds["n_crossings"].dims)
    if not 1 <= n_axes <= 2:
        raise UsageError(f"RESULTS: the frontier {path!r} has {n_axes} axes besides {ds.attrs.get('along')}; "
                         "plot draws a frontier over one axis or two (a panel per value of the shorter)")
    out = args.out or os.path.join(os.path.dirname(path), "plots", f"frontier_{ds.attrs['along']}.png")

    def draw(out):
        from ..study.frontier_plots import frontier_plot  # matplotlib only when drawing

        frontier_plot(ds, out)

    _write(args, out, draw)
    return 0


def _write(args, out: str, draw) -> None:
    """``draw(out)``, its folder made first; a place that cannot be written is one line naming
    --out, and the folders this made for it are removed again."""
    from ..study.outdir import OutDirError, make_dir

    option = "--out" if args.out else "--out (default: beside RESULTS)"
    if os.path.isdir(out):
        raise UsageError(f"{option}: {out!r} is a directory; give a file name ending in .png, .pdf or .svg")
    try:
        created = make_dir(os.path.dirname(os.path.abspath(out)))
    except OutDirError as e:
        raise UsageError(f"{option}: {e}") from None
    try:
        draw(out)
    except OSError as e:
        for d in reversed(created):
            with contextlib.suppress(OSError):
                os.rmdir(d)
        raise UsageError(f"{option}: cannot write {out!r}: {e.strerror or e}") from None
    print(out)


def load(path: str):
    """("results" or "frontier", the dataset, the file it came from) for RESULTS; otherwise a
    :class:`UsageError` saying what ``path`` is and what plot draws."""
    if os.path.isdir(path):
        for name in ("results.nc", "frontier.nc"):
            if os.path.isfile(os.path.join(path, name)):
                path = os.path.join(path, name)
                break
        else:
            unfinished = ("; the sweep there has not finished: run it again to resume it"
                          if os.path.exists(os.path.join(path, "study.json")) else
                          "; the frontier there has not finished: run it again to resume it"
                          if os.path.exists(os.path.join(path, "frontier.json")) else "")
            raise UsageError(f"RESULTS: {path!r} holds no results.nc or frontier.nc{unfinished}; {ACCEPTS}")
    try:
        with open(path, "rb") as fh:
            head = fh.read(64)
    except FileNotFoundError:
        raise UsageError(f"RESULTS: {path!r} does not exist; {ACCEPTS}") from None
    except OSError as e:
        raise UsageError(f"RESULTS: cannot read {path!r} ({e.strerror}); {ACCEPTS}") from None
    if not head.startswith(b"CDF"):
        raise UsageError(f"RESULTS: {path!r} is {_what(path, head)}; {ACCEPTS}")
    import xarray as xr

    try:
        with xr.open_dataset(path, engine="scipy") as ds:
            ds = ds.load()
    except Exception as e:  # noqa: BLE001 - any unreadable NetCDF: one line, not xarray's chained tracebacks
        raise UsageError(f"RESULTS: {path!r} is a damaged NetCDF file ({type(e).__name__}); {ACCEPTS}") from None
    if "status" in ds.data_vars and "study" in ds.attrs:
        return "results", ds, path
    if "n_crossings" in ds.data_vars and "along" in ds.attrs:
        return "frontier", ds, path
    raise UsageError(f"RESULTS: {path!r} is a NetCDF dataset, but neither a sweep's results nor a frontier; {ACCEPTS}")


def _what(path: str, head: bytes) -> str:
    """What a file that is not NetCDF-3 is, for the message: by its first bytes, then its name."""
    name, folder = os.path.basename(path), os.path.basename(os.path.dirname(os.path.abspath(path)))
    if head.startswith(b"\x89HDF\r\n\x1a\n"):
        return "a NetCDF-4/HDF5 file (plot reads the NetCDF-3 files blfdsc writes)"
    if head.startswith(b"\x89PNG") or head.lstrip().startswith((b"<?xml", b"<svg")) or head.startswith(b"%PDF"):
        return "a figure, not data"
    if head.startswith(b"PK\x03\x04"):  # .npz
        if folder == "chunks" and name.startswith("chunk_"):
            return "a chunk of a sweep's results"
        return "a frontier's saved state (state.npz)" if name == "state.npz" else "a NumPy archive (.npz)"
    if head.startswith(b"\x93NUMPY"):
        return "a sweep's cell order (order.npy)" if name == "order.npy" else "a NumPy array (.npy)"
    known = {"study.json": "a sweep's study record (study.json)", "frontier.json": "a frontier's record (frontier.json)",
             "manifest.json": "the record of the files blfdsc wrote there (manifest.json)"}
    if name in known:
        return known[name]
    if name.endswith(".toml"):
        return "a study file (run it with blfdsc sweep, then plot its results)"
    with contextlib.suppress(OSError, ValueError, UnicodeDecodeError):
        if os.path.getsize(path) > 1 << 24:  # a record is small: do not read a large file through
            raise ValueError
        with open(path, encoding="utf-8") as fh:
            rec = json.load(fh)
        if isinstance(rec, dict) and "config" in rec:
            return "a sweep's study record" if "fingerprint" in rec else "a frontier's record"
    return "not a NetCDF file"
