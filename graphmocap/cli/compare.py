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
    p.add_argument("--points", action="store_true", help="compare single-marker tracking (no rigid body)")
    p.add_argument("--markers", default=None, help="with --points: comma-separated marker IDs (default: all)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the subcommand with the parsed ``args``; returns the exit code."""
    if args.points:
        return _run_points(args)
    from graphmocap.io.take_io import read_reference, read_take

    take = read_take(args.take)
    reference = read_reference(args.take)  # the recording's own poses (reference/), compared, never tracked
    comp = run_compare(
        take, parse_methods(args.methods), load_settings(args.config), args.lag, args.take, args.json, reference
    )
    emit_comparison(take, comp, args.json, args.plot)
    return 0


def _run_points(args: argparse.Namespace) -> int:
    """``compare --points``: every method on the take's single markers."""
    import json

    from graphmocap.io.points_io import read_points_take
    from graphmocap.tools.points import compare_points, parse_markers, points_table

    take = read_points_take(args.take)
    report, results = compare_points(
        take,
        parse_methods(args.methods),
        load_settings(args.config),
        markers=parse_markers(args.markers),
        lag_s=args.lag,
        name=args.take,
    )
    if args.plot:
        from graphmocap.plots.points import plot_points_comparison
        from graphmocap.points.truth import marker_truth
        from graphmocap.tools.points import point_bounds

        truth = marker_truth(take)
        ids = [m for m in report["markers"] if m in truth]
        plot_points_comparison(
            take, results, args.plot, truth=truth or None, bounds=point_bounds(take, ids), title=str(args.take)
        )
    if args.json:
        print(json.dumps(report, allow_nan=True))
    else:
        print(points_table(report))
        if args.plot:
            print(f"wrote {args.plot}")
    return 0
