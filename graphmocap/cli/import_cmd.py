"""``graphmocap import FORMAT ...``: turn another system's recording into an ordinary take folder.

One sub-subcommand per format, from :data:`IMPORTERS` (format name → ``(register, run)``); a new format
adds its pair there. ``graphmocap import survive REC.rec.gz --out TAKE`` reads a libsurvive playback file
(SteamVR Lighthouse sweep hits, :mod:`graphmocap.io.survive`); ``graphmocap import ndi RAW --rig RIG.yaml
--bodies B.yaml --out TAKE`` an NDI raw file (:mod:`graphmocap.cli.import_ndi`).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

from graphmocap.cli.common import CliError
from graphmocap.cli.import_ndi import register_ndi, run_ndi

__all__ = ["register", "run", "IMPORTERS"]


def _pair(text: str, what: str) -> tuple[float, float]:
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 2:
        raise CliError(f"{what} must be START,END (seconds), got {text!r}")
    try:
        return float(parts[0]), float(parts[1])
    except ValueError:
        raise CliError(f"{what} must be START,END (seconds), got {text!r}") from None


def _register_survive(sub: argparse._SubParsersAction) -> None:
    from graphmocap.io.survive import DEFAULT_NOISE_RAD, DEFAULT_RATE_HZ

    p = sub.add_parser("survive", help="a libsurvive playback file (SteamVR Lighthouse, .rec.gz + .json)")
    p.add_argument("recording", help="the .rec.gz (or plain text) recording")
    p.add_argument("--out", required=True, help="take folder to write")
    p.add_argument("--config", default=None, help="libsurvive config JSON (default: RECORDING + .json)")
    p.add_argument("--devices", default=None, help="devices to keep, e.g. T20,KN0 (default: all)")
    p.add_argument("--stations", default=None, help="station indices to keep, e.g. 0,1 (default: all)")
    p.add_argument(
        "--span", default=None, help="START,END seconds from the start of the recording (its first line) to keep"
    )
    p.add_argument(
        "--rate",
        type=float,
        default=None,
        help=f"frame rate in Hz (default {DEFAULT_RATE_HZ[1]:g} for LH1, {DEFAULT_RATE_HZ[2]:g} for LH2)",
    )
    p.add_argument("--noise-rad", type=float, default=DEFAULT_NOISE_RAD, help="angle noise for rig.yaml (rad)")


def _run_survive(args: argparse.Namespace) -> int:
    from graphmocap.io.survive import import_survive, write_imported

    span = _pair(args.span, "--span") if args.span else None
    imp = import_survive(
        args.recording,
        config=args.config,
        devices=args.devices,
        stations=args.stations,
        span=span,
        rate_hz=args.rate,
        noise_rad=args.noise_rad,
    )
    for w in imp.warnings:
        print(f"warning: {w}", file=sys.stderr)
    write_imported(imp, args.out)
    take = imp.take
    gen = take.meta["generation"]
    print(
        f"imported LH{gen} {args.recording}: {len(take.observations)} hits of {len(take.bodies)} device(s) "
        f"({', '.join(b.name for b in take.bodies)}) from station(s) {','.join(map(str, take.meta['stations']))}, "
        f"{take.n_frames} frames at {take.rate_hz:g} Hz; reference poses for {len(imp.reference)}; wrote {args.out}"
    )
    return 0


#: Format name → (add its sub-parser, run it).
IMPORTERS: dict[str, tuple[Callable[[argparse._SubParsersAction], None], Callable[[argparse.Namespace], int]]] = {
    "survive": (_register_survive, _run_survive),
    "ndi": (register_ndi, run_ndi),
}


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``graphmocap import`` (one sub-subcommand per entry of :data:`IMPORTERS`)."""
    p = sub.add_parser("import", help="import another system's recording as a take")
    fmt = p.add_subparsers(dest="format", required=True)
    for add, _ in IMPORTERS.values():
        add(fmt)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the importer named by ``args.format``; returns the exit code."""
    return IMPORTERS[args.format][1](args)
