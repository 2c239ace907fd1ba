"""``blfdsc list params|metrics|references``: the names the API, the CLI and study files accept or
return, with their meaning and unit, read from the library's own tables.

* ``params``: :data:`blfdsc_jax.model.params.INFO` (paper symbol, meaning, unit), ``DEFAULTS``,
  ``PRESETS`` and ``RULES`` (plus the barrier rule |e_θ(0)| < k_θ of :mod:`blfdsc_jax.sim.rollout`);
* ``metrics``: :data:`blfdsc_jax.study.dataset.METRIC_INFO` (the datasets' ``long_name`` and
  ``units``: every metric a run reports, and the variables a sweep derives from them);
* ``references``: the descriptions of :data:`blfdsc_jax.model.references.REFERENCES`.
"""

from __future__ import annotations

import json

from ..model import params as P

WHAT = ("params", "metrics", "references")


def add_parser(sub):
    s = sub.add_parser("list", help="list the parameter names, the metric names or the reference trajectories")
    s.add_argument("what", choices=WHAT,
                   help="params: names, defaults, units and rules; metrics: what a run reports, with units; "
                        "references: the built-in trajectories and their formulas")
    s.add_argument("--json", action="store_true", help="print exactly one JSON object (name -> its fields)")


def params_table() -> dict[str, dict]:
    """Canonical name → paper symbol, meaning, unit, default, each preset's value, rule, and
    ``same_as``: the name whose value a ``None`` default takes (``plant_mass`` → ``mass``)."""
    from ..sim.rollout import BARRIER_RULE

    out = {}
    for name in P.CANONICAL_NAMES:
        symbol, meaning, unit = P.INFO[name]
        rule = f"{name} {P.RULES[name]}" + (f"; {BARRIER_RULE}" if name == "k_theta" else "")
        out[name] = {"symbol": symbol, "meaning": meaning, "unit": unit, "default": P.DEFAULTS[name],
                     "presets": {k: v[name] for k, v in P.PRESETS.items()}, "rule": rule,
                     "per_axis": name in P.VECTOR_NAMES, "same_as": P.NOMINAL_OF.get(name)}
    return out


def metrics_table() -> dict[str, dict]:
    """Metric name → meaning and unit (the datasets' long names and units; "" where not a number)."""
    from ..sim.sensitivity import SMOOTH
    from ..study.dataset import METRIC_INFO

    out = {k: {"meaning": m, "unit": u} for k, (m, u) in METRIC_INFO.items()}
    out["d_<metric>_d_<name>"] = {
        "meaning": "sensitivity d(metric)/d(parameter NAME), steps held (rollout(sensitivities=...), simulate "
                   "--sensitivity, a study's sensitivities), for the smooth metrics: " + ", ".join(SMOOTH),
        "unit": "the metric's unit / the parameter's"}
    return out


def references_table() -> dict[str, dict]:
    """Built-in reference name → its formula (ζ_d(t), ψ_d(t)) and whether it is the default."""
    from ..model.references import REFERENCES
    from ..sim.config import SimConfig

    default = SimConfig().reference.name
    return {k: {"description": r.description, "default": k == default} for k, r in REFERENCES.items()}


TABLES = {"params": params_table, "metrics": metrics_table, "references": references_table}


def _number(v, same_as=None) -> str:
    if v is None and same_as:  # plant_*: the controller's own value
        return f"= {same_as}"
    return f"{v:g}" if isinstance(v, (int, float)) else str(v)


def _params_text(table) -> list[str]:
    """One line per name; the value column is the first preset's, the others' follow where they differ."""
    first, *others = P.PRESETS
    lines = [f"{'name':<11} {'symbol':<6} {'unit':<7} {first:<14} meaning; rule"]
    for name, r in table.items():
        value = r["presets"][first]
        diff = [f"{k} {_number(r['presets'][k], r['same_as'])}" for k in others if r["presets"][k] != value]
        shown = _number(value, r["same_as"]) + (f" ({', '.join(diff)})" if diff else "")
        axes = " (one value, or per axis: per_axis(phi, theta, psi), --set NAME=a,b,c)" if r["per_axis"] else ""
        lines.append(f"{name:<11} {r['symbol']:<6} {r['unit']:<7} {shown:<14} {r['meaning']}{axes}; {r['rule']}")
    return lines


def _text(what: str, table) -> str:
    if what == "params":
        return "\n".join(_params_text(table))
    if what == "metrics":
        return "\n".join(f"{name:<22} {r['unit']:<10} {r['meaning']}" for name, r in table.items())
    return "\n".join(f"{name:<17} {r['description']}" + ("  (default)" if r["default"] else "")
                     for name, r in table.items())


def run(args) -> int:
    table = TABLES[args.what]()
    print(json.dumps(table) if args.json else _text(args.what, table))
    return 0
