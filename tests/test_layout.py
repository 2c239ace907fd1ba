"""The package's layout: imports point one way (model → analysis → sim → study → cli), no cycles.

Read from the source with ``ast`` (every import, also those inside functions), so a lazy import
cannot hide a layering violation or a cycle.
"""

import ast
import os

import pytest

PKG_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "blfdsc_jax")
LAYERS = ("model", "analysis", "sim", "study", "cli")
ALLOWED = {
    "model": {"model"},
    "analysis": {"model", "analysis"},
    "sim": {"model", "analysis", "sim"},
    "study": {"model", "analysis", "sim", "study"},
    "cli": {"model", "analysis", "sim", "study", "cli"},
}
"""Which folders a folder's modules may import; top-level leaf modules (``provenance``, ...) may be
imported from anywhere and import nothing of the package themselves."""


def _modules():
    out = {}
    for root, dirs, files in os.walk(PKG_DIR):
        dirs[:] = [d for d in dirs if d != "__pycache__"]
        for f in files:
            if f.endswith(".py"):
                rel = os.path.relpath(os.path.join(root, f), PKG_DIR)[:-3].split(os.sep)
                is_pkg = rel[-1] == "__init__"
                name = ".".join(["blfdsc_jax"] + (rel[:-1] if is_pkg else rel))
                out[name] = (os.path.join(root, f), is_pkg)
    return out


MODULES = _modules()


def _imports(name):
    path, is_pkg = MODULES[name]
    package = name if is_pkg else name.rsplit(".", 1)[0]
    tree = ast.parse(open(path).read(), path)
    deps = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            bases = [a.name for a in node.names]
            names = [None] * len(bases)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[: len(parts) - node.level + 1] + ([node.module] if node.module else []))
            else:
                base = node.module
            bases = [base] * len(node.names)
            names = [a.name for a in node.names]
        else:
            continue
        for base, n in zip(bases, names):
            if not base.startswith("blfdsc_jax"):
                continue
            full = f"{base}.{n}" if n else base
            deps.add(full if full in MODULES else base)
    deps.discard(name)
    return deps


GRAPH = {m: _imports(m) for m in MODULES}


def _layer(module):
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in LAYERS else None


def test_every_folder_of_the_pipeline_exists():
    for layer in LAYERS:
        assert f"blfdsc_jax.{layer}" in MODULES, layer


def layer_violations(graph):
    """(module, dependency) pairs that break :data:`ALLOWED` (or import the package root)."""
    bad = []
    for module, deps in graph.items():
        layer = _layer(module)
        if layer is None:
            continue
        for dep in deps:
            dep_layer = _layer(dep)
            if dep == "blfdsc_jax" or (dep_layer is not None and dep_layer not in ALLOWED[layer]):
                bad.append((module, dep))
    return sorted(bad)


def find_cycle(graph):
    """One import cycle as a list of modules, or None."""
    state, stack = {}, []

    def visit(m):
        state[m] = "open"
        stack.append(m)
        for d in sorted(graph.get(m, ())):
            if d == "blfdsc_jax" or d not in graph:
                continue
            if state.get(d) == "open":
                return stack[stack.index(d):] + [d]
            if d not in state:
                found = visit(d)
                if found:
                    return found
        stack.pop()
        state[m] = "done"
        return None

    for m in sorted(graph):
        if m != "blfdsc_jax" and m not in state:
            found = visit(m)
            if found:
                return found
    return None


def test_imports_point_one_way():
    assert layer_violations(GRAPH) == []


def test_top_level_leaf_modules_import_nothing_of_the_package():
    for m in MODULES:
        if m.count(".") == 1 and _layer(m) is None:
            assert not GRAPH[m], f"{m} imports {sorted(GRAPH[m])}"


def test_no_import_cycles():
    cycle = find_cycle({m: d for m, d in GRAPH.items() if m != "blfdsc_jax"})
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_the_checkers_catch_violations():
    """Synthetic graphs: a model module importing sim, a cycle, a lazy import seen by the parser."""
    assert layer_violations({"blfdsc_jax.model.a": {"blfdsc_jax.sim.b"}}) == [("blfdsc_jax.model.a", "blfdsc_jax.sim.b")]
    assert layer_violations({"blfdsc_jax.sim.a": {"blfdsc_jax"}}) == [("blfdsc_jax.sim.a", "blfdsc_jax")]
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None
    deps = _imports("blfdsc_jax.sim.rollout")
    assert "blfdsc_jax.sim.schemes" in deps and "blfdsc_jax.model.params" in deps
    assert "blfdsc_jax.study.figures" in _imports("blfdsc_jax.cli.simulate")  # imported inside a function


def test_ml_dtypes_is_not_the_release_excluded_for_its_import_time():
    """pyproject.toml excludes ml_dtypes 0.7.0 (its import took 0.8-0.9 s here against 0.01 s for
    0.6.0, paid by every CLI call; docs/design-notes.md, "ml_dtypes 0.7.0"): the installed one honours that."""
    from importlib.metadata import version

    with open(os.path.join(os.path.dirname(PKG_DIR), "pyproject.toml")) as fh:
        assert '"ml_dtypes>=0.4,!=0.7.0"' in fh.read()
    assert version("ml_dtypes") != "0.7.0"
