"""A sampled study's dataset and summary: the ``sample`` coordinates, the design in the
attributes, the probabilities with their intervals (:mod:`.probability`) and the Sobol indices
(:mod:`.sobol`), and the closing lines of ``blfdsc sweep``.

The dataset of a sampled study has the grid axes and then a ``sample`` dimension (the design's
points, index 0 … size − 1); each sampled parameter is a coordinate along it (its values), and a
Saltelli design labels its points with ``sample_block`` (``A``, ``B``, ``AB:<name>``).  Its
attributes hold the method, seed and distributions (``sample_*``) and the whole summary as JSON
(``summary``), which ``DIR/summary.json`` also holds.
"""

from __future__ import annotations

import json

import numpy as np

from . import probability as PR
from . import sampling as SM
from . import variables as V


def sample_coords(st) -> dict:
    """The coordinates of the ``sample`` dimension: its index, each sampled parameter's values (with
    the distribution in its attributes) and, for a Saltelli design, the block of each point."""
    sp = st.sample
    design = sp.design()
    out = {"sample": ("sample", np.arange(sp.size, dtype=np.int32),
                      {"long_name": f"point of the {sp.method} design (the same points in every grid cell)",
                       "units": "1"})}
    for name, dist in sp.params.items():
        out[name] = ("sample", np.asarray(design.values[name], float),
                     {**V.attributes(name), "distribution": dist.text})
    if sp.indices:
        out["sample_block"] = ("sample", design.block.astype(str),
                               {"long_name": "block of the Saltelli design: A, B or AB:<name> (A with <name> from B)"})
    return out


def attach_summary(ds, st) -> str:
    """Add the design and the summary to ``ds.attrs``; returns the summary as JSON text (summary.json)."""
    sp = st.sample
    summary = PR.summarize(ds, sp.to_json(), seed=sp.seed, indices=sp.indices)
    text = PR.to_json(summary)
    ds.attrs.update(sample_method=sp.method, sample_seed=int(sp.seed), sample_n=int(sp.n),
                    sample_points=int(sp.size), sample_distributions=json.dumps(sp.to_json()["params"]),
                    sample_description=SM.describe(sp), summary=text)
    return text


def load_summary(ds) -> dict | None:
    """The summary a sampled dataset carries (None for a grid's dataset)."""
    text = ds.attrs.get("summary")
    return json.loads(text) if text else None


def closing_lines(ds, out: str, max_cells: int = 8) -> list[str]:
    """What ``blfdsc sweep`` says after a sampled study: per grid cell (at most ``max_cells``) P(ok),
    blf_held, pitch_held with their intervals and what was counted apart, then the largest Sobol
    indices of each target."""
    import os

    summary = load_summary(ds)
    lines = [f"probabilities: {summary['interval']} {int(100 * summary['confidence'])} % intervals, "
             f"in {os.path.join(out, 'summary.json')}"]
    cells = summary["cells"]
    for cell in cells[:max_cells]:
        at = ", ".join(f"{k} = {v:g}" for k, v in cell["at"].items())
        lines.append(("  " + at + ": " if at else "  ") + PR.headline(cell))
        for target, res in (cell.get("indices") or {}).items():
            lines.append(f"    Sobol indices of {target} (first / total, n = {res['n_used']} rows): "
                         + _indices_text(res))
    if len(cells) > max_cells:
        lines.append(f"  ... and {len(cells) - max_cells} more cells")
    return lines


def _indices_text(res: dict) -> str:
    if res.get("note"):
        return "undefined: " + res["note"]
    first, total = res["first_order"], res["total_order"]
    order = sorted(total, key=lambda k: -(total[k]["value"] or 0))
    return ", ".join(f"{k} {first[k]['value']:.2f}/{total[k]['value']:.2f}" for k in order)
