"""``graphmocap info TAKE``: summarise a take."""

from __future__ import annotations

import argparse
import json

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``graphmocap info`` to the subcommands."""
    p = sub.add_parser("info", help="summarise a take")
    p.add_argument("take", help="take folder")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the subcommand with the parsed ``args``; returns the exit code."""
    from graphmocap.io.take_io import read_take
    from graphmocap.tools.info import take_info
    from graphmocap.tools.report import info_table

    info = take_info(read_take(args.take), path=args.take)
    if args.json:
        print(json.dumps(info))
    else:
        print(info_table(info))
    return 0
