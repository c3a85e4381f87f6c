"""``graphmocap sweep``: accuracy versus number of cameras (the document's Fig. 4)."""

from __future__ import annotations

import argparse
import json

from graphmocap.cli.common import load_settings, parse_methods

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``graphmocap sweep`` to the subcommands."""
    p = sub.add_parser("sweep", help="accuracy versus number of cameras (the document's Fig. 4)")
    p.add_argument("--cameras", default="4,8,12,20,40", help="comma-separated camera counts")
    p.add_argument("--scenario", default="scenarios/clean.yaml")
    p.add_argument("--methods", default="baseline,fixed-lag,batch")
    p.add_argument("--frames", type=int, default=None, help="shorten each simulated take to this many frames")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--plot", default=None, help="write the figure to this PNG")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the subcommand with the parsed ``args``; returns the exit code."""
    from graphmocap.io.scenario import load_scenario, scenario_bodies, scenario_rig
    from graphmocap.tools.report import sweep_table
    from graphmocap.tools.sweep import sweep_cameras

    counts = [int(c) for c in args.cameras.split(",") if c.strip()]
    if not counts or min(counts) < 1:
        raise ValueError("--cameras needs positive integers, e.g. 4,8,12,20,40")
    sc = load_scenario(args.scenario)
    if sc["motion"]["type"] != "synthetic":
        raise ValueError(f"{args.scenario}: the camera sweep needs a synthetic-motion scenario")
    res = sweep_cameras(
        sc,
        counts,
        parse_methods(args.methods),
        load_settings(None),
        seed=args.seed,
        frames=args.frames,
        rig=scenario_rig(sc),
        bodies=scenario_bodies(sc),
    )
    if args.plot:
        from graphmocap.plots import plot_sweep

        plot_sweep(res, args.plot)
    if args.json:
        print(json.dumps(res))
    else:
        print(sweep_table(res))
        if args.plot:
            print(f"plot: {args.plot}")
    return 0
