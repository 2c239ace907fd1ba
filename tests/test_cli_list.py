"""What the CLI says about itself: `blfdsc --version`, a help text for every option, and
`blfdsc list params|metrics|references` (text and --json) complete against the library's names."""

import argparse
import json

import pytest

import blfdsc_jax as bj
from blfdsc_jax.cli import build_parser, main
from blfdsc_jax.model import params as P


def run_cli(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def _subparsers(parser):
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return sub.choices


def test_version(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"blfdsc {bj.__version__}"


def test_every_option_of_every_command_has_help():
    parser = build_parser()
    commands = _subparsers(parser)
    assert set(commands) == {"simulate", "sweep", "plot", "frontier", "list"}
    missing = []
    for name, p in [("blfdsc", parser), *commands.items()]:
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction):
                continue
            if not a.help or a.help == argparse.SUPPRESS:
                missing.append(f"{name} {'/'.join(a.option_strings) or a.dest}")
    assert missing == []


def test_list_params_text_and_json(capsys):
    code, out, err = run_cli(capsys, "list", "params")
    assert code == 0 and err == ""
    rows = {line.split()[0]: line for line in out.splitlines()[1:]}
    assert list(rows) == list(P.CANONICAL_NAMES)
    for name, line in rows.items():
        assert P.INFO[name][2] in line and P.RULES[name] in line, name
    assert "1.2 (level 0)" in rows["theta0"]  # the presets differ only in theta0
    assert "per_axis(phi, theta, psi)" in rows["K_eta"] and "per_axis" in rows["A_eta"]
    assert "|e_theta(0)| < k_theta" in rows["k_theta"]

    code, out, err = run_cli(capsys, "list", "params", "--json")
    table = json.loads(out)
    assert list(table) == list(P.CANONICAL_NAMES)
    for name, r in table.items():
        assert r["unit"] and r["meaning"] and r["symbol"] and r["rule"].startswith(name), name
        assert r["default"] == P.DEFAULTS[name]
        assert r["presets"] == {k: v[name] for k, v in P.PRESETS.items()}
        assert r["per_axis"] == (name in ("K_eta", "A_eta"))


def test_list_params_shows_what_a_plant_value_defaults_to(capsys):
    """plant_* default to the controller's own value (None in the tables): the list says which."""
    code, out, err = run_cli(capsys, "list", "params")
    rows = {line.split()[0]: line for line in out.splitlines()[1:]}
    assert "None" not in out
    for plant, nominal in P.NOMINAL_OF.items():
        assert f"= {nominal} " in rows[plant], rows[plant]
    table = json.loads(run_cli(capsys, "list", "params", "--json")[1])
    assert table["plant_Ixx"]["same_as"] == "Ixx" and table["k_zeta"]["same_as"] is None


def test_nothing_cites_a_file_the_repository_does_not_have(capsys):
    """MODEL.md is not in the repository: the references' texts (and the package) cite the paper's
    equations and the project's README and docs instead."""
    import os

    import blfdsc_jax

    assert "MODEL.md" not in run_cli(capsys, "list", "references")[1]
    pkg = os.path.dirname(blfdsc_jax.__file__)
    cited = [os.path.relpath(os.path.join(d, f), pkg) for d, _, files in os.walk(pkg) for f in files
             if f.endswith(".py") and "MODEL.md" in open(os.path.join(d, f), encoding="utf-8").read()]
    assert [c for c in cited if c != os.path.join("sim", "metrics.py")] == []  # metrics.py: the numerics' owner's


def test_list_metrics_covers_every_metric_a_rollout_returns(capsys):
    res = bj.rollout(horizon=0.05, dt=2.5e-5)
    code, out, err = run_cli(capsys, "list", "metrics", "--json")
    assert code == 0
    table = json.loads(out)
    assert set(res) - set(table) == set()
    for name in res:
        assert table[name]["meaning"], name
    code, out, err = run_cli(capsys, "list", "metrics")
    listed = {line.split()[0] for line in out.splitlines()}
    assert set(res) <= listed


def test_list_references(capsys):
    code, out, err = run_cli(capsys, "list", "references", "--json")
    table = json.loads(out)
    assert list(table) == list(bj.REFERENCES)
    assert [k for k, r in table.items() if r["default"]] == ["involute"]
    assert all(r["description"] == bj.REFERENCES[k].description for k, r in table.items())
    code, out, err = run_cli(capsys, "list", "references")
    assert [line.split()[0] for line in out.splitlines()] == list(bj.REFERENCES)


def test_list_bad_choice_is_one_line(capsys):
    code, out, err = run_cli(capsys, "list", "gains")
    assert code == 2 and out == ""
    assert err.startswith("blfdsc: error: argument what: invalid choice: 'gains'") and len(err.splitlines()) == 1
