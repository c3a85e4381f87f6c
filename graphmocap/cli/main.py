"""Command-line interface: a thin adapter over library calls.

Every subcommand parses its arguments, calls one library function that returns a result object,
and prints or writes it. Each lives in its own module (``graphmocap/cli/<name>.py``, with
``register(sub)`` and ``run(args)``); this module only builds the parser from :data:`SUBCOMMANDS`.
``main(argv)`` returns the exit code and is what the tests call.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

import graphmocap.cli.import_cmd as import_cmd  # `import` is a keyword: the module is import_cmd
from graphmocap import __version__
from graphmocap.cli import (
    bench,
    calibrate,
    compare,
    demo,
    evaluate,
    export,
    info,
    live,
    replay,
    simulate,
    study,
    sweep,
    track,
)
from graphmocap.cli.common import CliError

__all__ = ["main", "entry", "build_parser", "SUBCOMMANDS"]

#: The subcommand modules, in the order ``graphmocap --help`` lists them.
SUBCOMMANDS = (
    simulate,
    info,
    track,
    evaluate,
    bench,
    compare,
    demo,
    sweep,
    export,
    replay,
    live,
    study,
    import_cmd,
    calibrate,
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="graphmocap",
        description="6-DoF rigid-body tracking from one-dimensional (linear) cameras.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    for module in SUBCOMMANDS:
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI with ``argv`` (default ``sys.argv[1:]``); returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(list(argv) if argv is not None else None)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("graphmocap: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
    except (CliError, ValueError, FileNotFoundError, KeyError, OSError) as exc:
        # one readable line, no traceback: the library's errors name file and line themselves
        msg = str(exc) if not isinstance(exc, KeyError) else f"unknown name {exc}"
        print(f"graphmocap {args.command}: error: {msg}", file=sys.stderr)
        return 2


def entry() -> None:
    """Console-script entry point."""
    sys.exit(main())
