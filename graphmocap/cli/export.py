"""``graphmocap export RESULT_DIR --format F --out FILE``: export a result folder as C3D, TUM or CSV."""

from __future__ import annotations

import argparse

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``graphmocap export`` to the subcommands."""
    p = sub.add_parser("export", help="export a result folder as C3D, TUM, CSV or NDI 3D/6D")
    p.add_argument("result", help="result folder written by `graphmocap track`")
    p.add_argument("--format", required=True, choices=["c3d", "tum", "csv", "ndi3d", "ndi6d"])
    p.add_argument("--out", required=True, help="output file (or folder for TUM with several bodies)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the subcommand with the parsed ``args``; returns the exit code."""
    from graphmocap.io.export import export_result

    written = export_result(args.result, args.format, args.out)
    for w in written if isinstance(written, list | tuple) else [written]:
        print(f"wrote {w}")
    return 0
