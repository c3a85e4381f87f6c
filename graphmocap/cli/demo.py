"""``graphmocap demo``: simulate the default scenario and compare the methods on it."""

from __future__ import annotations

import argparse

from graphmocap.cli.common import emit_comparison, load_settings, parse_methods, run_compare

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``graphmocap demo`` to the subcommands."""
    p = sub.add_parser("demo", help="simulate the default scenario and compare the methods on it")
    p.add_argument("--scenario", default="scenarios/default.yaml", help="scenario YAML (default: the shipped default)")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--methods", default="baseline,fixed-lag,batch")
    p.add_argument("--plot", default="graphmocap-demo.png", help="comparison figure (PNG)")
    p.add_argument("--out", default=None, help="keep the simulated take in this folder (default: a temporary one)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the subcommand with the parsed ``args``; returns the exit code."""
    import tempfile

    from graphmocap.io.scenario import simulate_scenario_file
    from graphmocap.io.take_io import read_take, write_take

    sim = simulate_scenario_file(args.scenario, seed=args.seed)
    with tempfile.TemporaryDirectory(prefix="graphmocap-demo-") as tmp:
        folder = args.out or tmp
        write_take(sim, folder)
        take = read_take(folder)  # what a user's take goes through: the files, not the in-memory object
        if not args.json:
            print(f"simulated {args.scenario}: {take.n_frames} frames, {len(take.observations)} planes -> {folder}")
        comp = run_compare(take, parse_methods(args.methods), load_settings(None), None, str(args.scenario), args.json)
        emit_comparison(take, comp, args.json, args.plot)
    return 0
