"""``graphmocap track TAKE --method M --out DIR``: track the bodies of a take."""

from __future__ import annotations

import argparse
import sys

from graphmocap.cli.common import CliError, load_settings

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``graphmocap track`` to the subcommands."""
    p = sub.add_parser("track", help="track the bodies of a take")
    p.add_argument("take", help="take folder")
    p.add_argument("--method", default="fixed-lag", choices=["baseline", "fixed-lag", "batch"])
    p.add_argument("--direction", default="forward", choices=["forward", "backward", "both"], help="baseline only")
    p.add_argument("--lag", type=float, default=None, help="fixed-lag window in seconds")
    p.add_argument("--config", default=None, help="solver settings YAML (default: configs/solvers/default.yaml)")
    p.add_argument("--out", required=True, help="result folder")
    p.add_argument(
        "--points", action="store_true", help="track single markers (no bodies.yaml needed): points.csv, C3D"
    )
    p.add_argument("--markers", default=None, help="with --points: comma-separated marker IDs (default: all)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the subcommand with the parsed ``args``; returns the exit code."""
    from graphmocap.cli.progress import progress_bar
    from graphmocap.io.results import write_result
    from graphmocap.io.take_io import read_take
    from graphmocap.tools.track import convergence_warnings, run_method

    if args.points:
        return _run_points(args)
    if args.markers is not None:
        raise CliError("--markers needs --points")
    take = read_take(args.take)
    settings = load_settings(args.config)
    total = take.n_frames * max(1, len(take.bodies))
    with progress_bar(total, f"{args.method}") as bar:
        result = run_method(take, args.method, settings, direction=args.direction, lag_s=args.lag, progress=bar)
    write_result(result, args.out, take)
    for line in convergence_warnings(result):
        print(line, file=sys.stderr)
    n_failed = {name: int((t.status == "failed").sum()) for name, t in result.tracks.items()}
    fps = take.n_frames / result.seconds if result.seconds > 0 else float("nan")
    print(f"{args.method}: {take.n_frames} frames in {result.seconds:.2f} s ({fps:,.0f} frames/s); wrote {args.out}")
    for name, nf in n_failed.items():
        print(f"  {name}: {nf} failed frames")
    return 0


def _run_points(args: argparse.Namespace) -> int:
    """``track --points``: single markers, written as points.csv, points.c3d and result.json."""
    from graphmocap.cli.progress import progress_bar
    from graphmocap.io.points_io import read_points_take, write_points_result
    from graphmocap.tools.points import parse_markers
    from graphmocap.tools.track import run_method

    if args.direction != "forward":
        raise CliError("--direction applies to the bodies' baseline, not to --points")
    take = read_points_take(args.take)
    settings = load_settings(args.config)
    markers = parse_markers(args.markers)
    n_markers = len(markers) if markers is not None else len(set(take.observations.marker.tolist()))
    with progress_bar(take.n_frames * max(1, n_markers), f"{args.method} points") as bar:
        result = run_method(take, args.method, settings, lag_s=args.lag, progress=bar, points=True, markers=markers)
    write_points_result(result, args.out, take)
    for m, ok in (result.info.get("converged") or {}).items():
        if not ok:
            print(
                f"warning: {args.method} re-weighting did not settle for marker {m} "
                f"({result.info['iterations'][m]} rounds, the irls_iterations cap)",
                file=sys.stderr,
            )
    mf = take.n_frames * len(result.tracks)
    rate = mf / result.seconds if result.seconds > 0 else float("nan")
    print(
        f"{args.method} --points: {len(result.tracks)} markers x {take.n_frames} frames in {result.seconds:.2f} s "
        f"({rate:,.0f} marker-frames/s); wrote {args.out}"
    )
    for m, t in result.tracks.items():
        counts = {s: int((t.status == s).sum()) for s in ("solved", "predicted", "failed")}
        print(f"  marker {m}: {counts['solved']} solved, {counts['predicted']} predicted, {counts['failed']} failed")
    return 0
