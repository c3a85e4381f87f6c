"""``graphmocap import ndi RAW --rig RIG.yaml --bodies B.yaml --out TAKE``: an NDI raw file as a readings take.

The ``import`` subcommand (``cli/import_cmd.py``) wires this in with :func:`register_ndi` / :func:`run_ndi`;
:func:`main` runs it on its own as well (``python -m graphmocap.cli.import_ndi ndi RAW ...``).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

__all__ = ["register_ndi", "run_ndi", "main"]


def register_ndi(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``ndi`` importer to the sub-parsers of ``graphmocap import``."""
    p = sub.add_parser("ndi", help="an NDI raw file (R#nnn.Snn) as a readings take")
    p.add_argument("raw", help="NDI floating-point raw file (items = markers, subitems = sensors)")
    p.add_argument("--rig", required=True, help="rig.yaml whose camera IDs are the sensor numbers 0, 1, ...")
    p.add_argument("--bodies", help="bodies.yaml with the markers (marker ID = NDI item + 1)")
    p.add_argument("--out", required=True, help="take folder to write")
    p.set_defaults(func=run_ndi)
    return p


def run_ndi(args: argparse.Namespace) -> int:
    """Run the importer with the parsed ``args``; returns the exit code."""
    from graphmocap.tools.import_ndi import import_ndi

    res = import_ndi(args.raw, args.rig, args.bodies, args.out)
    for line in res.lines():
        print(line)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``ndi RAW --rig ... --out ...`` on its own: returns the exit code (2 for bad input, naming file and place)."""
    parser = argparse.ArgumentParser(prog="graphmocap import")
    sub = parser.add_subparsers(dest="importer", required=True)
    register_ndi(sub)
    args = parser.parse_args(list(argv) if argv is not None else None)
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError, KeyError, OSError) as exc:
        print(f"graphmocap import: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
