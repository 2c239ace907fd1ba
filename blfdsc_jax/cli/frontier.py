"""``blfdsc frontier``: for every cell of a grid, where along one parameter the outcome changes."""

from __future__ import annotations

import contextlib
import os
import sys

from .common import UsageError, make_out_dir, parse_number
from .sweep import build_study, cluster_session, setup_devices, study_args, where_text


def add_parser(sub):
    s = sub.add_parser("frontier", help="where an outcome changes along one parameter, bracketed to a tolerance, "
                                        "for every cell of the other axes")
    s.add_argument("study", nargs="?", default=None, metavar="STUDY.toml",
                   help="study file; its [frontier] table gives along/range/outcome/tol/scan (the options override it)")
    s.add_argument("--along", default=None, metavar="NAME=LO:HI",
                   help="the parameter searched and its range, e.g. k_zeta=0.5:4")
    s.add_argument("--outcome", default=None, metavar="SPEC",
                   help="what must hold: ok (status ok; default), a boolean metric (blf_held), or a comparison "
                        "(rms_position_error<0.01); several joined by ',' must all hold")
    s.add_argument("--tol", default=None, metavar="T",
                   help="bisect until each bracket is at most T * max(1, |value|) wide (default 1e-3)")
    s.add_argument("--scan", default=None, metavar="N",
                   help="values of the coarse scan per cell, ends included (default 9); every change it finds is kept")
    study_args(s, "frontier")


def run(args) -> int:
    from ..study import frontier as F, spec as S
    from ..study.outdir import CLI

    n_devices = setup_devices(args)
    stack = contextlib.ExitStack()  # the cluster, closed when the run ends however it ends
    try:
        st = build_study(args, default_study=None)
        along = rng = None
        if args.along is not None:
            if "=" not in args.along:
                raise UsageError(f"--along takes NAME=LO:HI, got {args.along!r}")
            along, rng = (p.strip() for p in args.along.split("=", 1))
        tol = None if args.tol is None else parse_number("tol", args.tol)
        scan = None
        if args.scan is not None:
            v = parse_number("scan", args.scan)
            if v != int(v):
                raise UsageError(f"scan must be an integer >= 2, got {args.scan!r}")
            scan = int(v)
        fs = F.spec_from_study(st, along=along, rng=rng, outcome=args.outcome, tol=tol, scan=scan)
        F.check_frontier(fs)
        if st.name == "cli":
            st.name = f"frontier_{fs.along}"
        out = args.out or os.path.join("out", st.name)
        pool = stack.enter_context(cluster_session(args, st.dtype))  # joined and asked before anything is written
        make_out_dir(out)  # before anything runs or is printed
        asked = fs.study.chunk
        fs = F.claim_frontier(fs, out, args.force, CLI)  # so is a directory refused
        say = (lambda msg: None) if args.quiet else (lambda msg: print(msg, file=sys.stderr, flush=True))
        if fs.study.chunk != asked:
            say(f"note: resuming with the directory's chunk of {fs.study.chunk} lanes, not {asked}: this frontier's "
                "numbers do not depend on the chunk")
        if st.sensitivities:
            say(f"note: the study's sensitivities ({', '.join(st.sensitivities)}) are computed by sweep, not by frontier")
        say(f"frontier of '{fs.outcome}' along {fs.along} in [{fs.lo:g}, {fs.hi:g}] (tol {fs.tol:g}, scan {fs.scan}) "
            f"over {st.n_cells} cell(s), {st.horizon:g} s at {st.dt_text}, on {where_text(pool, n_devices)} -> {out}")
        ds = F.run_frontier(fs, out, devices=None if pool else n_devices, progress=say, claimed=True, options=CLI,
                            cluster=pool)
    except S.StudyError as e:
        raise UsageError(str(e)) from None
    except KeyboardInterrupt:
        print("blfdsc: interrupted; the frontier's state is kept (state.npz): run the same command again to resume",
              file=sys.stderr)
        return 130
    finally:
        stack.close()
    print("\n".join(summary(ds, out)))
    return 0


def summary(ds, out: str) -> list[str]:
    """Where it was written, how many cells have a resolved boundary (and how many are bounded by
    invalid configurations), and the boundaries of a small grid, with where invalid values bound
    each cell's search."""
    import numpy as np

    first = ds.isel(crossing=0)
    res = np.asarray(first["resolved"].values, bool)
    n_cross = np.asarray(ds["n_crossings"].values)
    bounded = np.asarray(ds["bounded_by_invalid"].values, bool)
    lines = [f"wrote {os.path.join(out, 'frontier.nc')}"
             + (f" and {os.path.join(out, 'plots', 'frontier.png')}" if 1 <= n_cross.ndim <= 2 else ""),
             f"cells: {int(res.sum())} of {res.size} with a resolved boundary, {int((n_cross == 0).sum())} without a "
             f"change in the range, {int((~res & (n_cross > 0)).sum())} unresolved"
             + (f", {int(bounded.sum())} bounded by invalid configurations" if bounded.any() else "")
             + f"; {int(ds.attrs['rollouts'])} rollouts, {int(ds.attrs['iterations'])} bisection iterations"]
    if res.size <= 12:
        along = ds.attrs["along"]
        dims = list(first["resolved"].dims)
        scan = np.asarray(ds[f"scan_{along}"].values, float)
        status = np.asarray(ds["scan_status"].transpose(*dims, f"scan_{along}").values)
        for idx in np.ndindex(res.shape):
            cell = ", ".join(f"{d} = {float(ds[d].values[i]):g}" for d, i in zip(dims, idx))
            lo, hi = float(first["frontier_lo"].values[idx]), float(first["frontier_hi"].values[idx])
            valid, bound = invalid_bound(along, scan, status[idx])
            if not valid.any():
                lines.append(f"  {cell or 'the cell'}: no valid {along} in the range (every scanned value is an "
                             "invalid configuration)")
                continue
            if np.isfinite(lo):
                text = f"{'boundary' if res[idx] else 'unresolved'} {along} in [{lo:.6g}, {hi:.6g}]"
            elif bound:
                text = f"no change in {along} in [{scan[valid].min():.6g}, {scan[valid].max():.6g}]"
            else:
                text = "no change"
            lines.append(f"  {cell or 'the cell'}: {text}"
                         + (f" (+{int(n_cross[idx]) - 1} more crossings)" if n_cross[idx] > 1 else "")
                         + (f"; {bound}" if bound else ""))
    return lines


def invalid_bound(along: str, scan, status) -> tuple:
    """(valid scan points, where the invalid ones bound the search: "the scan's k_zeta <= -0.375 are
    invalid configurations (they bound the search)", or "" when none is invalid)."""
    import numpy as np

    from ..sim.config import STATUS

    valid = np.asarray(status) != STATUS.index("invalid_config")
    if valid.all() or not valid.any():
        return valid, ""
    first, last = np.nonzero(valid)[0][[0, -1]]
    parts = []
    if first > 0:
        parts.append(f"{along} <= {scan[first - 1]:.6g}")
    inside = [f"{scan[i]:.6g}" for i in range(first, last + 1) if not valid[i]]
    if inside:
        parts.append(f"{along} = {', '.join(inside)}")
    if last < len(valid) - 1:
        parts.append(f"{along} >= {scan[last + 1]:.6g}")
    return valid, f"the scan's {' and '.join(parts)} are invalid configurations (they bound the search)"
