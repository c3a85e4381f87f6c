"""``graphmocap simulate OUT_TAKE``: simulate a take from a scenario file."""

from __future__ import annotations

import argparse

from graphmocap.cli.common import CliError

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``graphmocap simulate`` to the subcommands."""
    p = sub.add_parser("simulate", help="simulate a take from a scenario file")
    p.add_argument("out", help="output take folder")
    p.add_argument("--scenario", default="scenarios/default.yaml", help="scenario YAML (default: the shipped default)")
    p.add_argument("--seed", type=int, default=None, help="random seed (overrides the scenario's)")
    p.add_argument("--readings", action="store_true", help="write raw readings (u, px) instead of world planes")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the subcommand with the parsed ``args``; returns the exit code."""
    from graphmocap.io.scenario import simulate_scenario_file
    from graphmocap.io.take_io import write_take

    take = simulate_scenario_file(args.scenario, seed=args.seed)
    readings = take.observations.reading if args.readings else None
    if args.readings and readings is None:
        raise CliError("this scenario did not record raw readings; run without --readings")
    write_take(take, args.out, readings=readings)
    print(f"wrote {args.out}: {take.n_frames} frames, {len(take.observations)} planes, {len(take.bodies)} bodies")
    return 0
