"""Command-line interface: a thin adapter over library calls.

Every subcommand parses its arguments, calls one library function that returns a result object,
and prints or writes it. ``main(argv)`` returns the exit code and is what the tests call.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

__all__ = ["main", "entry", "build_parser"]


class CliError(Exception):
    """An error to report as one readable line (exit code 2)."""


def _add_simulate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("simulate", help="simulate a take from a scenario file")
    p.add_argument("out", help="output take folder")
    p.add_argument("--scenario", default="scenarios/default.yaml", help="scenario YAML (default: the shipped default)")
    p.add_argument("--seed", type=int, default=None, help="random seed (overrides the scenario's)")
    p.add_argument("--readings", action="store_true", help="write raw readings (u, px) instead of world planes")
    p.set_defaults(func=_cmd_simulate)


def _cmd_simulate(args: argparse.Namespace) -> int:
    from graphmocap.io.scenario import simulate_scenario_file
    from graphmocap.io.take_io import write_take

    take = simulate_scenario_file(args.scenario, seed=args.seed)
    readings = take.meta.get("readings_u") if args.readings else None
    if args.readings and readings is None:
        raise CliError("this scenario did not record raw readings; run without --readings")
    write_take(take, args.out, readings=readings)
    print(f"wrote {args.out}: {take.n_frames} frames, {len(take.observations)} planes, {len(take.bodies)} bodies")
    return 0


def _add_info(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("info", help="summarise a take")
    p.add_argument("take", help="take folder")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_info)


def _cmd_info(args: argparse.Namespace) -> int:
    from graphmocap.io.take_io import read_take
    from graphmocap.tools.info import take_info

    info = take_info(read_take(args.take), path=args.take)
    if args.json:
        print(json.dumps(info))
    else:
        print(info_text(info))
    return 0


def info_text(info: dict) -> str:
    lines = [
        f"take       {info['path'] or '(in memory)'}",
        f"rate       {info['rate_hz']:g} Hz, {info['frames']} frames, {info['duration_s']:.3f} s",
        f"cameras    {info['cameras']}",
        f"planes     {info['planes']} ({info['planes_per_frame_mean']:.1f}/frame mean, "
        f"min {info['planes_per_frame_min']}, max {info['planes_per_frame_max']})",
        f"empty      {info['empty_frames']} frames without planes",
    ]
    for b in info["bodies"]:
        lines.append(
            f"body       {b['name']}: {b['markers']} markers, {b['planes_per_frame_mean']:.1f} planes/frame, "
            f"{b['underdetermined_frames']} frames with < 6 planes"
        )
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="graphmocap",
        description="6-DoF rigid-body tracking from one-dimensional (linear) cameras.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    _add_simulate(sub)
    _add_info(sub)
    from graphmocap.cli import commands

    commands.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI with ``argv`` (default ``sys.argv[1:]``); returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(list(argv) if argv is not None else None)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("graphmocap: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
    except (CliError, ValueError, FileNotFoundError, KeyError, OSError) as exc:
        # one readable line, no traceback: the library's errors name file and line themselves
        msg = str(exc) if not isinstance(exc, KeyError) else f"unknown name {exc}"
        print(f"graphmocap {args.command}: error: {msg}", file=sys.stderr)
        return 2


def entry() -> None:
    """Console-script entry point."""
    sys.exit(main())
