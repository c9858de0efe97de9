"""The ``piezod`` command: one module per group of subcommands.

``plan`` (piezod plan), ``paper``, ``emulate``, ``serve``, and ``jobs`` (the REST API's client:
submit, jobs, job, status, estop, cancel, pause, resume, clear-fault, queue), with ``common``
(the curve flags plan and submit share) and ``display`` (how jobs and robots are shown). I/O
lives here: flags and files in, tables, JSON and plots out. Errors a user can fix are printed
as one line and exit with status 2; nothing else is caught. Each module imports what its command
needs only when it runs, so that `piezod estop` starts without numpy.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from piezod import __version__
from piezod.errors import PiezodError


def build_parser() -> argparse.ArgumentParser:
    # Imported here, not above: the daemon's worker processes run the `piezod` script again before
    # each task (see piezod.daemon.workers), and all of the commands at import cost 60 ms of each.
    from piezod.cli import emulate, jobs, paper, plan, serve

    parser = argparse.ArgumentParser(
        prog="piezod",
        description="Plan and drive a mobile piezorobot along a curve by the switching leg method.",
    )
    parser.add_argument("--version", action="version", version=f"piezod {__version__}")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for module in (plan, emulate, serve, jobs, paper):
        module.register(commands)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.handler(args))
    except PiezodError as err:
        print(f"piezod: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("piezod: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader (e.g. `| head`) went away: not an error of ours
        sys.stdout = None  # type: ignore[assignment]
        return 0


__all__ = ["build_parser", "main"]
