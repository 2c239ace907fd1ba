"""The documentation cannot drift: the CLI reference is the parsers' own text, README stays a front
page whose set-up commands are the ones CI and a fresh clone run, and its links and figure exist.

(The code blocks and command lines of README.md and docs/ are run by test_readme.py; the site is
built with ``mkdocs build --strict`` by .ci/run, which fails on a broken link or a page missing from
the navigation.)  No JAX program is compiled here: only the argparse parsers are built.
"""

import argparse
import os
import re

from blfdsc_jax.cli import build_parser
from blfdsc_jax.cli import reference as R

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CLI_PAGE = os.path.join(REPO, "docs", "guide", "cli-reference.md")
README = os.path.join(REPO, "README.md")
SETUP = ('python3 -m venv .venv && .venv/bin/pip install -e ".[test]" && .venv/bin/blfdsc sweep\n'
         '.venv/bin/python -m pytest -q\n')
"""README's two set-up commands, exactly: .ci/run and the tests rely on them (the first runs
studies/default.toml, which test_readme.py runs as an example file)."""
README_MAX_LINES = 250


def _read(path):
    with open(path, encoding="utf-8") as fh:
        return fh.read()


def test_the_cli_reference_page_is_generated_from_the_parsers():
    """The committed page is exactly the generator's output: after changing an option, regenerate it
    with ``python -m blfdsc_jax.cli.reference > docs/guide/cli-reference.md``."""
    assert _read(CLI_PAGE) == R.markdown(), (
        "docs/guide/cli-reference.md is out of date: python -m blfdsc_jax.cli.reference > docs/guide/cli-reference.md")


def test_every_option_of_every_command_is_on_the_cli_reference_page():
    """Against the live parsers, independently of how the generator lays the page out: every
    command has its section, and every option string and positional of it is in that section."""
    page = _read(CLI_PAGE)
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    sections = dict(re.findall(r"^## (\S+)\n(.*?)(?=^## |\Z)", page, re.S | re.M))
    assert set(sub.choices) | {"blfdsc"} == set(sections)
    for name, command in [("blfdsc", parser), *sub.choices.items()]:
        for action in R.options(command):
            assert f"`{R.invocation(action)}`" in sections[name], (name, action.option_strings or action.dest)
            for option in action.option_strings:
                assert option in sections[name], (name, option)
        # nothing but --help is left out
        shown = {o for a in R.options(command) for o in a.option_strings}
        assert set(command._option_string_actions) - shown <= {"-h", "--help"}, name


def test_the_generator_sees_a_new_option():
    """The check above is not vacuous: an option added to a parser changes the page."""
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    sub.choices["simulate"].add_argument("--brand-new", metavar="X", help="an option the page does not have")
    text = R.markdown(parser)
    assert "* `--brand-new X`: an option the page does not have" in text and text != _read(CLI_PAGE)


def test_readme_is_a_front_page_whose_setup_commands_come_first():
    text = _read(README)
    assert len(text.splitlines()) <= README_MAX_LINES
    first = re.search(r"^```bash\n(.*?)^```", text, re.S | re.M)
    assert first.group(1) == SETUP
    assert text.index("```") == first.start()  # no other block before them


def test_readme_links_and_figure_exist():
    """README is read on its own (on a forge, from a clone): every relative link and image it has
    points at a file of the repository (mkdocs checks the site's links, not README's)."""
    text = _read(README)
    targets = re.findall(r"\]\(([^)\s]+)\)", text)
    local = [t.split("#")[0] for t in targets if not re.match(r"[a-z]+://", t)]
    assert any(t.endswith(".png") for t in local)
    missing = [t for t in local if not os.path.exists(os.path.join(REPO, t))]
    assert missing == []


def test_the_docs_extra_and_ci_build_the_site():
    """The docs extra names what mkdocs.yml uses, and CI builds the site strictly."""
    pyproject, ci, mkdocs = (_read(os.path.join(REPO, p)) for p in ("pyproject.toml", ".ci/run", "mkdocs.yml"))
    extra = re.search(r"^docs = \[(.*)\]$", pyproject, re.M).group(1)
    for package in ("mkdocs", "mkdocs-material", "mkdocstrings[python]"):
        assert f'"{package}' in extra, package
    assert "mkdocs build --strict" in ci and '".[test,docs]"' in ci
    assert "name: material" in mkdocs and "mkdocstrings" in mkdocs
