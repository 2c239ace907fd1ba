"""Every snippet of the documentation (README.md, studies/README.md and the site's pages docs/**/*.md)
and every example study file runs.

The blocks are found by their fence language, not by their text, so the pages may be rewritten
freely.  Each block is in one file only (docs/index.md includes README's sections with
pymdownx.snippets' ``--8<--`` lines, which are no blocks here), so none runs twice:

* ```python blocks: each runs in a fresh interpreter (cwd a temporary directory, this checkout
  first on ``sys.path``) and must exit 0.  A slow snippet should use a short horizon itself.  A
  ``print(...)`` line with a comment says what it prints: ``print(x.shape)  # (2, 3)``, or
  ``# (2, 3): why`` (the output, then ``: `` and words); the output must be exactly that.
* ```toml blocks: each is written to a file and run as
  ``blfdsc sweep FILE --horizon 0.05 --chunk 8 --out TMP --quiet`` (the CLI's ``main``; a sampled
  study with ``--samples 8``); must exit 0.
* ``blfdsc ...`` command lines, in ```bash blocks and in inline code spans (e.g. `srun ... blfdsc
  sweep ...`): every one is parsed by the CLI's own parser (``cli.build_parser``), so its command
  and options exist.  A usage synopsis (a line with ``[optional]`` parts) is not parsed whole:
  each ``--option`` it names must be an option of its command.  Run for real, in a temporary
  directory, are the cheap commands: ``blfdsc simulate ...`` with ``--horizon 0.01`` appended (the
  last ``--horizon`` wins) and ``blfdsc list ...``.  ``sweep`` lines are only parsed (running a study
  is the toml blocks' and the example files' job), and so are ``plot`` lines (they need results)
  and ``--version``/``--help``.  A command line written in several places is checked once (where it
  appears first), so the pages may repeat a command at no cost.
* the example study files ``studies/*.toml``: each runs as ``blfdsc sweep FILE --horizon 0.01
  --chunk 8 --out TMP --quiet`` (a sampled study with ``--samples 8``); studies/default.toml is also
  what README's first command runs.
* ```py blocks: code this machine cannot run (a SLURM cluster): not run, but each says why in its
  first line, compiles, and every ``bj.NAME(...)`` it calls must exist and take the keywords given.

Other shell lines (pip, pytest, python benchmarks/...) are not checked.
"""

import argparse
import glob
import os
import re
import shlex
import subprocess
import sys

import pytest

from blfdsc_jax.cli import build_parser, main
from blfdsc_jax.cli.common import UsageError

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
READMES = [p for p in (os.path.join(REPO, "README.md"), os.path.join(REPO, "studies", "README.md"))
           if os.path.exists(p)] + sorted(glob.glob(os.path.join(REPO, "docs", "**", "*.md"), recursive=True))
"""Every page whose blocks and command lines are checked: the two READMEs and the site's pages."""
FENCE = re.compile(r"^```([\w+-]*)[^\n]*\n(.*?)^```", re.M | re.S)
INLINE = re.compile(r"(?<!`)`([^`\n]+)`(?!`)")


def _blocks(lang):
    """(id, text) of every fenced block of the language, id = file:line."""
    out = []
    for path in READMES:
        text = open(path, encoding="utf-8").read()
        for m in FENCE.finditer(text):
            if m.group(1).lower() == lang:
                line = text.count("\n", 0, m.start()) + 1
                out.append((f"{os.path.relpath(path, REPO)}:{line}", m.group(2)))
    return out


def _command_lines(block):
    """Logical lines of a shell block: a trailing backslash or an indented next line continues one."""
    lines = []
    for raw in block.splitlines():
        if not raw.strip() or raw.lstrip().startswith("#"):
            continue
        if lines and (lines[-1].endswith("\\") or raw[:1].isspace()):
            lines[-1] = lines[-1].rstrip("\\").rstrip() + " " + raw.strip()
        else:
            lines.append(raw.strip())
    return lines


def _blfdsc_argvs(line):
    """The argument texts of every ``blfdsc`` invocation in a shell line (``a && b; c | d``); a bare
    ``blfdsc`` is a mention of the program, not a command line."""
    out = []
    for part in re.split(r"&&|\|\||;|\|(?=\s)", line):
        words = part.split()
        for i, w in enumerate(words):
            if os.path.basename(w) == "blfdsc":
                if words[i + 1:]:
                    out.append(" ".join(words[i + 1:]))
                break
    return out


def _commands():
    """(id, argument text) of every distinct blfdsc command line in bash blocks and inline code, at
    its first place (a command repeated on another page, or in the tour and the guide, runs once)."""
    out = []
    for where, block in _blocks("bash"):
        for line in _command_lines(block):
            out += [(where, args) for args in _blfdsc_argvs(line)]
    for path in READMES:
        text = FENCE.sub(lambda m: "\n" * m.group(0).count("\n"), open(path, encoding="utf-8").read())
        for m in INLINE.finditer(text):
            where = f"{os.path.relpath(path, REPO)}:{text.count(chr(10), 0, m.start()) + 1}"
            out += [(where, args) for args in _blfdsc_argvs(m.group(1))]
    first = {}
    for where, args in out:
        first.setdefault(" ".join(args.split()), (where, args))
    return list(first.values())


COMMANDS = _commands()
PARSER = build_parser()
SUBCOMMANDS = next(a for a in PARSER._actions if isinstance(a, argparse._SubParsersAction)).choices


def _synopsis_options(args):
    """The command and the --options a usage synopsis names (``[--dt DT|auto]``, ``--reduce a|b``)."""
    words = args.replace("[", " ").replace("]", " ").split()
    return words[0], sorted({w.split("=")[0] for w in words if w.startswith("--")})


def _parse(args):
    try:
        return PARSER.parse_args(shlex.split(args))
    except UsageError as e:
        pytest.fail(f"blfdsc {args}: {e}")


def test_the_readmes_have_something_to_check():
    assert _blocks("python") and _blocks("bash") and COMMANDS
    assert any(args.startswith("simulate") for _, args in COMMANDS)


@pytest.mark.parametrize("where,args", COMMANDS, ids=[f"{w} blfdsc {a}"[:90] for w, a in COMMANDS])
def test_command_line_parses(where, args, tmp_path, monkeypatch, capsys):
    if "[" in args:  # a usage synopsis
        command, options = _synopsis_options(args)
        assert command in SUBCOMMANDS, f"{where}: unknown command {command!r}"
        known = set(SUBCOMMANDS[command]._option_string_actions)
        assert [o for o in options if o not in known] == [], f"{where}: blfdsc {args}"
        return
    if args.split()[:1] in (["--version"], ["--help"], ["-h"]) or "--help" in args.split():
        return  # argparse exits on these; --version is tested in test_cli_list.py
    parsed = _parse(args)
    if parsed.command in ("simulate", "list"):
        monkeypatch.chdir(tmp_path)
        extra = ["--horizon", "0.01"] if parsed.command == "simulate" else []
        code = main(shlex.split(args) + extra)
        err = capsys.readouterr().err
        assert code == 0, f"{where}: blfdsc {args}: {err}"


def _env():
    """A fresh interpreter's environment: this checkout first on the path; the session's two host
    devices come with ``XLA_FLAGS`` (conftest), so the programs the session compiled are loaded."""
    return dict(os.environ, PYTHONPATH=REPO + os.pathsep + os.environ.get("PYTHONPATH", ""))


PRINTS = re.compile(r"^(\s*)print\((.*)\)\s+#\s*(.*?)\s*$")
"""A snippet's ``print(ARGS)  # OUTPUT`` or ``# OUTPUT: words`` line."""
EXPECT = (
    "def _readme_prints(where, show, want):\n"
    "    import contextlib, io\n"
    "    buf = io.StringIO()\n"
    "    with contextlib.redirect_stdout(buf):\n"
    "        show()\n"
    "    got = buf.getvalue().rstrip('\\n')\n"
    "    print(got)\n"
    "    assert got == want, f'{where}: prints {got!r}, its comment says {want!r}'\n")


def _checked_prints(where: str, code: str) -> tuple[str, int]:
    """The snippet with every commented ``print`` checked against its comment (:data:`PRINTS`); the
    number of prints checked."""
    path, fence = where.rsplit(":", 1)
    lines, n = [], 0
    for i, line in enumerate(code.splitlines()):
        m = PRINTS.match(line)
        if m:
            indent, args, comment = m.groups()
            at = f"{path}:{int(fence) + 1 + i}"  # the line in the README (the block starts after its fence)
            line = f"{indent}_readme_prints({at!r}, lambda: print({args}), {comment.split(': ', 1)[0]!r})"
            n += 1
        lines.append(line)
    return EXPECT + "\n".join(lines) + "\n", n


def test_a_commented_print_is_checked():
    code, n = _checked_prints("README.md:10", "import numpy as np\nprint(np.zeros((2, 3)).shape)  # (2, 3): a shape\n")
    assert n == 1
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and proc.stdout == "(2, 3)\n", proc.stderr
    code, _ = _checked_prints("README.md:10", "print(1 + 1)  # 3\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode != 0 and "README.md:11: prints '2', its comment says '3'" in proc.stderr, proc.stderr


@pytest.mark.parametrize("where,code", _blocks("python"), ids=[w for w, _ in _blocks("python")])
def test_python_snippet_runs(where, code, tmp_path):
    env = _env()
    code, _ = _checked_prints(where, code)
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, f"{where}:\n{proc.stderr[-3000:]}"


def _sweep(study, horizon, out, capsys, extra=()):
    code = main(["sweep", study, "--horizon", horizon, "--chunk", "8", "--out", out, "--quiet", *extra])  # the shared 8-lane program
    return code, capsys.readouterr().err


@pytest.mark.parametrize("where,text", _blocks("toml"), ids=[w for w, _ in _blocks("toml")])
def test_toml_study_snippet_runs(where, text, tmp_path, capsys):
    study = tmp_path / "snippet.toml"
    study.write_text(text)
    sampled = ["--samples", "8"] if "[sample]" in text else []  # one chunk of the design's points, as for the files
    code, err = _sweep(str(study), "0.05", str(tmp_path / "out"), capsys, sampled)
    assert code == 0, f"{where}: {err}"


EXAMPLES = sorted(glob.glob(os.path.join(REPO, "studies", "*.toml")))


@pytest.mark.parametrize("path", EXAMPLES, ids=[os.path.basename(p) for p in EXAMPLES])
def test_example_study_file_runs(path, tmp_path, capsys):
    """Each file as written, over 0.01 s, in chunks of 8 lanes: every file then shares one compiled
    program per scheme (a program's lane count is part of it) instead of compiling its own."""
    sampled = ["--samples", "8"] if "[sample]" in open(path).read() else []  # a design's 1,024+ points: its own run's
    code = main(["sweep", path, "--horizon", "0.01", "--chunk", "8", "--out", str(tmp_path / "out"), "--quiet", *sampled])
    err = capsys.readouterr().err
    assert code == 0, f"{os.path.relpath(path, REPO)}: {err}"


FRONTIERS = [p for p in EXAMPLES if "[frontier]" in open(p).read()]
SCRIPTS = sorted(glob.glob(os.path.join(REPO, "studies", "*.py")))
SCRIPT_ARGS = {"tuning.py": ["--scheme", "rk4", "--iterations", "1"]}  # RK4's sensitivity program: 4x cheaper to compile


@pytest.mark.parametrize("path", FRONTIERS, ids=[os.path.basename(p) for p in FRONTIERS])
def test_example_frontier_file_runs(path, tmp_path, capsys):
    """A study file with a [frontier] table also runs as `blfdsc frontier` (short horizon, coarse scan)."""
    code = main(["frontier", path, "--horizon", "0.01", "--scan", "3", "--tol", "0.2", "--chunk", "8", "--quiet",
                 "--out", str(tmp_path / "fr")])
    assert code == 0, f"{os.path.relpath(path, REPO)}: {capsys.readouterr().err}"
    assert (tmp_path / "fr" / "frontier.nc").exists()


@pytest.mark.parametrize("path", SCRIPTS, ids=[os.path.basename(p) for p in SCRIPTS])
def test_study_script_runs(path, tmp_path):
    """Every script in studies/ runs (short horizon, output in a temporary directory)."""
    args = SCRIPT_ARGS.get(os.path.basename(path), [])
    proc = subprocess.run([sys.executable, path, "--horizon", "0.05", *args, "--out", str(tmp_path / "o")], cwd=tmp_path,
                          capture_output=True, text=True, timeout=600, env=_env())
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert os.listdir(tmp_path / "o")


@pytest.mark.parametrize("path", SCRIPTS, ids=[os.path.basename(p) for p in SCRIPTS])
def test_study_script_never_replaces_a_file_it_did_not_write(path, tmp_path):
    """--out pointing at a folder of someone else's files: one error line, exit 2, the file untouched."""
    out = tmp_path / "mine"
    out.mkdir()
    name = os.path.basename(path).replace(".py", ".json")  # the very name the script writes
    (out / name).write_text("my notes")
    proc = subprocess.run([sys.executable, path, "--horizon", "0.05", "--out", str(out)], cwd=tmp_path,
                          capture_output=True, text=True, timeout=300, env=_env())
    err = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(err) == 1 and "error:" in err[0], proc.stderr[-2000:]
    assert (out / name).read_text() == "my notes" and sorted(os.listdir(out)) == [name]


def test_the_readme_says_trajectories_are_recorded_with_every_step_choice():
    """It said "Trajectories (record, --plot) need a fixed dt", but dt = "auto" and the stiff scheme
    record too (tests/test_auto_dt.py and tests/test_stiff.py record with them); the README's own
    `blfdsc simulate --preset paper --plot out/` runs the stiff scheme's adaptive steps."""
    text = " ".join(" ".join(open(p, encoding="utf-8").read() for p in READMES).split())
    assert "need a fixed dt" not in text.replace("`", "")  # docs/guide/python-api.md still said it, in code style
    assert "Trajectories (`record`, `--plot`) work with it as with a fixed step" in text  # choosing-steps.md
    assert "Every scheme and step records" in text  # cli.md


UNRUNNABLE = _blocks("py")
"""```py blocks: code this machine cannot run (a SLURM cluster through dask-jobqueue).  Each says
why in its first line, compiles, and every ``bj.NAME(...)`` it calls is a function of the package
taking the keywords it is given, so a renamed function or argument still fails here."""


@pytest.mark.parametrize("where,code", UNRUNNABLE, ids=[w for w, _ in UNRUNNABLE])
def test_unrunnable_snippet_says_why_and_names_real_calls(where, code):
    import ast
    import inspect

    import blfdsc_jax as bj

    first = code.lstrip().splitlines()[0]
    assert first.startswith("# not run by the documentation tests: "), f"{where}: the first line must say why"
    calls = [node for node in ast.walk(ast.parse(code, where)) if isinstance(node, ast.Call)
             and isinstance(node.func, ast.Attribute) and isinstance(node.func.value, ast.Name)
             and node.func.value.id == "bj"]
    assert calls, f"{where}: calls nothing of blfdsc_jax"
    for call in calls:
        fn = getattr(bj, call.func.attr, None)
        assert callable(fn), f"{where}: bj.{call.func.attr} is no function of blfdsc_jax"
        params = inspect.signature(fn).parameters
        takes_any = any(p.kind is p.VAR_KEYWORD for p in params.values())
        bad = [k.arg for k in call.keywords if k.arg is not None and k.arg not in params and not takes_any]
        assert bad == [], f"{where}: bj.{call.func.attr} takes no keyword {bad}"
