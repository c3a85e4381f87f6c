"""``graphmocap replay``: play a take out as a Lab Streaming Layer source stream at its real timing."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "replay",
        help="play a take as an LSL stream (stand-in for the capture hardware)",
        description="Stream a take one LSL sample per frame at its real timing (docs/live.md).",
    )
    p.add_argument("take", help="take folder")
    p.add_argument("--name", default="graphmocap-source", help="LSL stream name (default: graphmocap-source)")
    p.add_argument("--source-id", default=None, help="LSL source_id (default: the name)")
    p.add_argument("--speed", type=float, default=1.0, help="playback speed factor (default 1: real time)")
    p.add_argument("--loop", action="store_true", help="start over after the last frame (frame counter continues)")
    p.add_argument("--start-frame", type=int, default=0, help="first frame to send (default 0)")
    p.add_argument("--stop-frame", type=int, default=None, help="send the frames before this one only")
    p.add_argument(
        "--hold", action="store_true", help="after the last frame keep the stream open, silent, until stopped"
    )
    p.add_argument("--wait", type=float, default=0.0, help="wait up to S seconds for a consumer before starting")
    p.set_defaults(func=_cmd_replay)


def _cmd_replay(args: argparse.Namespace) -> int:
    from graphmocap.io.schema import read_rig
    from graphmocap.io.take_io import BODIES_FILE, read_take_with_readings
    from graphmocap.live.replay import replay

    if (Path(args.take) / BODIES_FILE).exists():
        take, readings = read_take_with_readings(args.take)
    else:  # a take of single markers (no bodies.yaml, for `live --points`): every marker of its planes
        from graphmocap.io.points_io import read_points_take_with_readings

        take, readings = read_points_take_with_readings(args.take)
    nominal = None
    if take.rig is not None:
        nominal = read_rig(Path(args.take) / "rig.yaml")[1]
    stop = threading.Event()
    old = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        rep = replay(
            take,
            readings,
            name=args.name,
            source_id=args.source_id,
            speed=args.speed,
            loop=args.loop,
            start_frame=args.start_frame,
            stop_frame=args.stop_frame,
            hold=args.hold,
            wait_s=args.wait,
            nominal_range_m=nominal,
            stop=stop,
            on_ready=lambda line: print(line, flush=True),
        )
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    print(f"replay: sent {rep['frames_sent']} frames in {rep['seconds']:.2f} s", file=sys.stdout, flush=True)
    return 0
