"""``graphmocap compare TAKE``: run several methods on a take and tabulate accuracy and speed."""

from __future__ import annotations

import argparse

from graphmocap.cli.common import emit_comparison, load_settings, parse_methods, run_compare

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``graphmocap compare`` to the subcommands."""
    p = sub.add_parser("compare", help="run several methods on a take and tabulate accuracy and speed")
    p.add_argument("take", help="take folder (with truth/ for accuracy figures)")
    p.add_argument("--methods", default="baseline,fixed-lag,batch", help="comma-separated methods")
    p.add_argument("--lag", type=float, default=None, help="fixed-lag window in seconds")
    p.add_argument("--config", default=None, help="solver settings YAML")
    p.add_argument("--json", action="store_true", help="print the JSON report only")
    p.add_argument("--plot", default=None, help="write the comparison figure to this PNG")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the subcommand with the parsed ``args``; returns the exit code."""
    from graphmocap.io.take_io import read_reference, read_take

    take = read_take(args.take)
    reference = read_reference(args.take)  # the recording's own poses (reference/), compared, never tracked
    comp = run_compare(
        take, parse_methods(args.methods), load_settings(args.config), args.lag, args.take, args.json, reference
    )
    emit_comparison(take, comp, args.json, args.plot)
    return 0
