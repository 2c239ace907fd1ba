"""``blfdsc plot``: redraw a heatmap from saved sweep results (no simulation)."""

from __future__ import annotations

import os

from .common import UsageError, parse_number


def add_parser(sub):
    p = sub.add_parser("plot", help="redraw a heatmap from saved sweep results (no simulation)")
    p.add_argument("results", metavar="RESULTS", help="results.nc or the sweep's output directory")
    p.add_argument("--x", required=True, metavar="AXIS", help="study axis on the horizontal axis")
    p.add_argument("--y", default=None, metavar="AXIS",
                   help="study axis on the vertical axis (leave out: a line, or a strip for booleans and status, "
                        "along --x)")
    p.add_argument("--metric", required=True, metavar="M",
                   help="variable of the results to colour the cells by (blfdsc list metrics; also status); "
                        "one component of a final-state vector as NAME[C], e.g. final_zeta[z] or final_eta[theta]")
    p.add_argument("--at", action="append", metavar="NAME=VALUE", help="fix another axis (nearest value)")
    p.add_argument("--reduce", default=None, metavar="R",
                   help="how to reduce the axes that are neither shown nor fixed: all or any (booleans), mean, min "
                        "or max (numbers and booleans), worst (status; the default for it); default per metric: "
                        "all for booleans, min for margins, max for errors")
    p.add_argument("--out", default=None, metavar="FILE.png", help="output PNG (default beside the results)")


def run(args) -> int:
    from ..study import dataset as D, spec as S, views

    try:
        ds = D.load_results(args.results)
    except S.StudyError as e:
        raise UsageError(str(e)) from None
    at = {}
    for item in args.at or ():
        if "=" not in item:
            raise UsageError(f"--at takes NAME=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        at[k.strip()] = parse_number(k.strip(), v)
    axes = {d: ds[d].values for d in ds["status"].dims}
    try:  # every rule before anything is written
        view = views.check_view(args.metric, args.x, args.y, at, args.reduce, axes, views.dataset_kind(ds))
    except views.PlotError as e:
        raise UsageError(str(e)) from None
    base = args.results if os.path.isdir(args.results) else os.path.dirname(os.path.abspath(args.results))
    out = args.out or os.path.join(base, "heatmaps", views.filename(view))
    from ..study import heatmaps as H  # matplotlib only when drawing

    H.heatmap(ds, view, out, title_prefix=ds.attrs.get("title", ""))
    print(out)
    return 0
