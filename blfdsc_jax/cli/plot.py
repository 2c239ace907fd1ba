"""``blfdsc plot``: redraw a heatmap from saved sweep results (no simulation)."""

from __future__ import annotations

import os

from .common import UsageError, parse_number


def add_parser(sub):
    p = sub.add_parser("plot", help="redraw a heatmap from saved sweep results (no simulation)")
    p.add_argument("results", metavar="RESULTS", help="results.nc or the sweep's output directory")
    p.add_argument("--x", required=True, metavar="AXIS")
    p.add_argument("--y", required=True, metavar="AXIS")
    p.add_argument("--metric", required=True, metavar="M")
    p.add_argument("--at", action="append", metavar="NAME=VALUE", help="fix another axis (nearest value)")
    p.add_argument("--reduce", default=None, choices=("all", "any", "mean", "min", "max"),
                   help="how to reduce the axes that are neither shown nor fixed (default per metric)")
    p.add_argument("--out", default=None, metavar="FILE.png", help="output PNG (default beside the results)")


def run(args) -> int:
    from ..study import dataset as D, heatmaps as H, spec as S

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
    base = args.results if os.path.isdir(args.results) else os.path.dirname(os.path.abspath(args.results))
    out = args.out or os.path.join(base, "heatmaps", f"{args.metric}_{args.y}_vs_{args.x}.png")
    try:
        H.slice_2d(ds, args.metric, args.x, args.y, at, args.reduce)  # validate before writing anything
        H.heatmap(ds, args.metric, args.x, args.y, out, at=at, reduce=args.reduce,
                  title_prefix=ds.attrs.get("title", ""))
    except H.PlotError as e:
        raise UsageError(str(e)) from None
    print(out)
    return 0
