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
    from graphmocap.io.points_io import is_points_result

    if is_points_result(args.result):
        return _run_points(args)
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


def _run_points(args: argparse.Namespace) -> int:
    """A ``track --points`` result folder against the take's marker truth (body truth + bodies.yaml)."""
    from graphmocap.io.points_io import read_points_result, read_points_take
    from graphmocap.tools.points import evaluate_points

    take = read_points_take(args.take)
    if not take.truth:
        raise ValueError(f"{args.take}: no truth/<body>.tum and bodies.yaml to derive the marker truth from")
    result = read_points_result(args.result)
    if result.tracks and next(iter(result.tracks.values())).n_frames != take.n_frames:
        raise ValueError(f"{args.result}: {next(iter(result.tracks.values())).n_frames} frames, take {take.n_frames}")
    report = evaluate_points(result, take)
    if args.json:
        print(json.dumps(report, allow_nan=True))
        return 0
    print(f"{'marker':>8} {'RMSE mm':>9} {'p95 mm':>9} {'max mm':>9} {'frames':>7} {'failed':>7} {'CRLB med':>9}")
    rows = list(report["markers"].items()) + [("all", report["all"])]
    for m, s in rows:
        print(
            f"{m:>8} {s['rmse_mm']:>9.4f} {s['p95_mm']:>9.4f} {s['max_mm']:>9.4f} {s['frames']:>7d} "
            f"{s['failed_frames']:>7d} {s['crlb_ratio_median']:>9.3f}"
        )
    return 0
