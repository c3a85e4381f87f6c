"""``graphmocap evaluate DIR TAKE``: compare a result folder with the take's truth."""

from __future__ import annotations

import argparse
import json

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``graphmocap evaluate`` to the subcommands."""
    p = sub.add_parser("evaluate", help="compare a result folder with the take's truth")
    p.add_argument("result", help="result folder written by `graphmocap track`")
    p.add_argument("take", help="take folder with truth/<body>.tum (or reference/<body>.tum)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the subcommand with the parsed ``args``; returns the exit code."""
    from graphmocap.io.results import read_result
    from graphmocap.io.take_io import read_reference, read_take
    from graphmocap.tools.evaluate import evaluate_result
    from graphmocap.tools.report import evaluate_table

    take = read_take(args.take)
    reference = read_reference(args.take)
    if not take.truth and not reference:
        raise ValueError(f"{args.take}: no truth/<body>.tum (nor reference/<body>.tum) files to evaluate against")
    result = read_result(args.result)[0]
    report = evaluate_result(result, take.truth, take, reference)
    keys = (
        "rmse_translation_mm",
        "rmse_rotation_deg",
        "p95_translation_mm",
        "max_translation_mm",
        "failed_frames",
        "frames",
    )
    if args.json:
        out = {"bodies": {n: {k: v[k] for k in keys} | v for n, v in report["bodies"].items()}}
        if "reference" in report:
            out["reference"] = report["reference"]
        print(json.dumps(out))
        return 0
    print(evaluate_table(report))
    return 0
