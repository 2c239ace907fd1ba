"""Counts in the text of an optimised (compiled) HLO module: ``compiled.as_text()``.

``hlo_stats`` is what the suite records (fusion kernels per computation, math instructions);
``op_counts`` and ``evals_per_lane`` are what ``soa_bench.py`` prints.
"""

from __future__ import annotations

import re

STATS_OPS = ("fusion", "sine", "cosine", "tanh", "exponential", "atan2", "sqrt", "divide", "custom-call")


def op_pattern(names):
    """Matches an instruction's op name where it is applied: `` sine(``."""
    return re.compile(r"\s(" + "|".join(re.escape(n) for n in names) + r")\(")


def hlo_stats(text):
    """Fusion kernels per computation (top 4 and total), math instructions by op, line count."""
    pat = op_pattern(STATS_OPS)
    per_comp, comp = {}, None
    ops = {k: 0 for k in STATS_OPS if k != "fusion"}
    for line in text.splitlines():
        if line and not line.startswith(" ") and line.rstrip().endswith("{"):
            m = re.match(r"(?:ENTRY\s+)?%?([\w.\-]+)", line)
            comp = m.group(1) if m else line[:40]
            continue
        if " = " not in line:
            continue
        m = pat.search(line.split(" = ", 1)[1].split(", metadata=")[0])
        if not m:
            continue
        if m.group(1) == "fusion":
            per_comp[comp] = per_comp.get(comp, 0) + 1
        else:
            ops[m.group(1)] += 1
    top = sorted(per_comp.items(), key=lambda kv: -kv[1])[:4]
    return {"fusions_total": sum(per_comp.values()), "fusions_by_computation": dict(top), "ops": ops,
            "lines": text.count("\n")}


def op_counts(text, ops):
    """Instructions of each op in every computation (fused ones included)."""
    found = op_pattern(ops).findall(text)
    return {op: found.count(op) for op in ops}


def evals_per_lane(text, B, ops=("sine", "cosine", "tanh", "exponential", "divide", "atan2")):
    """Elements each op computes, summed over its instructions and divided by B: evaluations per lane."""
    import numpy as np

    out = {}
    for op in ops:
        n = 0
        for dims in re.findall(r"= [a-z0-9]+\[([0-9,]*)\]\S* " + op + r"\(", text):
            n += int(np.prod([int(d) for d in dims.split(",") if d] or [1]))
        out[op] = n / B
    return out
