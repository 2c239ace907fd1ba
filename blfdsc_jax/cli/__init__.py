"""Command line: ``blfdsc simulate``, ``blfdsc sweep``, ``blfdsc plot``, ``blfdsc list``; one module
per command.

Each command module has ``add_parser(subparsers)`` and ``run(args) -> exit code``; the shared
parsing lives in :mod:`.common`.  Bad input ends with one line ``blfdsc: error: ...`` on stderr and
exit code 2, no traceback.
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import Sequence

from ..model import params as P
from ..provenance import __version__
from . import frontier, listing, plot, simulate, sweep
from .common import EXIT_USAGE, UsageError, _Parser

COMMANDS = {"simulate": simulate, "sweep": sweep, "frontier": frontier, "plot": plot, "list": listing}


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="blfdsc", description="BLF-DSC quadrotor closed loop: simulations and gain-condition sweeps.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}",
                        help="print the package version and exit")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for module in COMMANDS.values():
        module.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        return COMMANDS[args.command].run(args)
    except (UsageError, P.ParameterError) as e:
        msg = str(e).splitlines()[0] if str(e) else e.__class__.__name__
        print(f"blfdsc: error: {msg}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("blfdsc: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `blfdsc simulate --json | head`: the reader left; nothing to report
        try:  # Python's own flush of the dead pipe at exit would print a traceback-like warning
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        except OSError:
            pass
        return 141
