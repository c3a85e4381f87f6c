"""``graphmocap live``: track a live LSL source frame by frame, publish poses, write a result folder."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

__all__ = ["register", "live_configs"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "live",
        help="track a live LSL source and publish poses over LSL",
        description="Track every body of BODIES.yaml from an LSL source, one frame at a time (docs/live.md).",
    )
    p.add_argument("--source", required=True, help="source stream name or source_id")
    p.add_argument("--bodies", default=None, help="bodies.yaml (required unless --points)")
    p.add_argument(
        "--points", action="store_true", help="track single markers, no bodies.yaml (docs/points.md: live --points)"
    )
    p.add_argument("--markers", default=None, help="with --points: comma-separated marker IDs (default: all)")
    p.add_argument("--rig", default=None, help="rig.yaml (default: the one in the stream description)")
    p.add_argument("--out", required=True, help="result folder (as `graphmocap track --method fixed-lag --out`)")
    p.add_argument("--lag", type=float, default=None, help="fixed-lag window in seconds")
    p.add_argument("--config", default=None, help="solver settings YAML with numeric q_rotation/q_translation")
    p.add_argument("--q-from", default=None, help="take q per body from this offline result folder's result.json")
    p.add_argument("--publish", default="graphmocap-poses", help="pose stream name (default graphmocap-poses)")
    p.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    p.add_argument("--timeout", type=float, default=10.0, help="wait this long for the source (default 10 s)")
    p.add_argument("--end-after", type=float, default=10.0, help="finish when the source is gone this long (s)")
    p.add_argument("--max-gap", type=float, default=10.0, help="fill frame-counter gaps up to S seconds with rows")
    p.add_argument(
        "--wait-subscribers",
        type=float,
        default=0.0,
        help="before tracking, wait up to S s until both pose streams have a consumer (none missed)",
    )
    p.add_argument("--final-updates", type=int, default=0, help="extra iSAM2 iterations when the window is flushed")
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="shard the bodies over N worker processes (1: all in this process; default: 1 up to 4 bodies, "
        "then one per 4 bodies, at most one per core)",
    )
    p.set_defaults(func=_cmd_live)


def live_configs(settings: dict, bodies, lag_s: float | None, q_from: str | None, config_given: bool):
    """Per-body :class:`SmootherConfig` with numeric q, and a note line (or None).

    ``q_from``: q per body from an offline result folder's ``result.json`` (``info.q``), and the plane-noise
    scale that run applied (``info.plane_sigma_scale``, when the settings leave it ``auto``). Otherwise the
    settings must give numbers; without ``--config`` the shipped default's ``auto`` becomes the
    tracker's defaults (0.5, 0.05) with a note. Raises ValueError with one line.
    """
    import dataclasses

    from graphmocap.engine.config import SmootherConfig

    sm = dict(settings.get("smoother") or {})
    if lag_s is not None:
        sm["lag_s"] = float(lag_s)
    cfg = SmootherConfig.from_dict(sm)
    note = None
    if q_from is not None:
        path = Path(q_from) / "result.json"
        try:
            q = json.loads(path.read_text(encoding="utf-8"))["info"]["q"]
        except FileNotFoundError:
            raise ValueError(f"{path}: file not found (--q-from needs a result folder of `graphmocap track`)") from None
        except (KeyError, TypeError, json.JSONDecodeError):
            raise ValueError(f"{path}: no info.q (q per body) in this result") from None
        scales = json.loads(path.read_text(encoding="utf-8"))["info"].get("plane_sigma_scale") or {}
        out = {}
        for b in bodies:
            if b.name not in q:
                raise ValueError(f"{path}: no q for body {b.name!r} (it has {', '.join(q) or 'none'})")
            qr, qt = q[b.name]
            out[b.name] = dataclasses.replace(cfg, q_rotation=float(qr), q_translation=float(qt))
            if cfg.plane_sigma_scale == "auto" and b.name in scales:
                # the offline run's estimate of the plane noise (auto needs a whole take)
                out[b.name] = dataclasses.replace(out[b.name], plane_sigma_scale=float(scales[b.name]))
        return out, f"q from {path}"
    if cfg.q_is_auto:
        if config_given:
            raise ValueError(
                "live needs numeric q_rotation/q_translation: 'auto' estimates them from a whole take. "
                "Give numbers in --config, or --q-from RESULT_DIR of an offline `graphmocap track` run"
            )
        cfg = dataclasses.replace(
            cfg,
            q_rotation=0.5 if isinstance(cfg.q_rotation, str) else cfg.q_rotation,
            q_translation=0.05 if isinstance(cfg.q_translation, str) else cfg.q_translation,
        )
        note = (
            "q: the default settings say 'auto' (needs a whole take); using q_rotation 0.5, q_translation 0.05 "
            "(give --config or --q-from for your motion)"
        )
    return {b.name: cfg for b in bodies}, note


def _cmd_live(args: argparse.Namespace) -> int:
    from graphmocap.cli.common import CliError
    from graphmocap.io.schema import read_bodies, read_rig
    from graphmocap.io.solver_config import load_solver_config
    from graphmocap.live.session import LiveError, LiveOptions, LiveSession

    if args.points:
        return _cmd_live_points(args)
    if args.bodies is None:
        raise CliError("--bodies is required (or --points for single markers)")
    if args.markers is not None:
        raise CliError("--markers needs --points")
    if args.workers is not None and args.workers < 1:
        raise CliError(f"--workers must be at least 1, got {args.workers}")
    bodies = read_bodies(args.bodies)
    rig, nominal = (None, {})
    if args.rig is not None:
        rig, nominal = read_rig(args.rig)
    configs, note = live_configs(
        load_solver_config(args.config), bodies, args.lag, args.q_from, config_given=args.config is not None
    )
    if note:
        print(f"graphmocap live: {note}", file=sys.stderr)
    options = LiveOptions(
        source=args.source,
        bodies=bodies,
        out=Path(args.out),
        configs=configs,
        rig=rig,
        nominal_range_m=nominal,
        publish=args.publish,
        duration_s=args.duration,
        timeout_s=args.timeout,
        end_after_s=args.end_after,
        max_gap_s=args.max_gap,
        final_updates=args.final_updates,
        wait_subscribers_s=args.wait_subscribers,
        status_line=sys.stdout.isatty(),
        workers=args.workers,
    )
    try:
        info = LiveSession(options).run()
    except LiveError as exc:
        raise CliError(str(exc)) from None
    print(
        f"live: {info['frames_out']} frames ({info['frames_received']} samples received, "
        f"{info['frames_missing']} missing, {info['samples_malformed']} malformed; stopped by {info['stopped_by']}); "
        f"latency p50 {info['latency_ms_p50']:.2f} ms, p99 {info['latency_ms_p99']:.2f} ms; wrote {args.out}"
    )
    return 0


def _cmd_live_points(args: argparse.Namespace) -> int:
    """``live --points``: single markers from the source (:mod:`graphmocap.live.points_session`)."""
    from graphmocap.cli.common import CliError
    from graphmocap.io.schema import read_rig
    from graphmocap.io.solver_config import load_solver_config
    from graphmocap.live.points_session import PointsLiveError, PointsLiveOptions, PointsLiveSession
    from graphmocap.points import PointsConfig
    from graphmocap.tools.points import live_points_q, parse_markers

    if args.bodies is not None:
        raise CliError("--points tracks single markers: no --bodies")
    for flag, given in (("--workers", args.workers is not None), ("--final-updates", args.final_updates != 0)):
        if given:
            raise CliError(f"{flag} applies to bodies, not to --points")
    rig, nominal = (None, {})
    if args.rig is not None:
        rig, nominal = read_rig(args.rig)
    cfg = PointsConfig.from_settings(load_solver_config(args.config), lag_s=args.lag)
    q, note = live_points_q(cfg, args.q_from, config_given=args.config is not None)
    if note:
        print(f"graphmocap live: {note}", file=sys.stderr)
    publish = "graphmocap-points" if args.publish == "graphmocap-poses" else args.publish
    options = PointsLiveOptions(
        source=args.source,
        out=Path(args.out),
        cfg=cfg,
        q=q,
        markers=parse_markers(args.markers),
        rig=rig,
        nominal_range_m=nominal,
        publish=publish,
        duration_s=args.duration,
        timeout_s=args.timeout,
        end_after_s=args.end_after,
        max_gap_s=args.max_gap,
        wait_subscribers_s=args.wait_subscribers,
    )
    try:
        info = PointsLiveSession(options).run()
    except PointsLiveError as exc:
        raise CliError(str(exc)) from None
    print(
        f"live --points: {info['frames_out']} frames x {len(info['markers'])} markers "
        f"({info['frames_received']} samples received, {info['frames_missing']} missing, "
        f"{info['samples_malformed']} malformed; stopped by {info['stopped_by']}); "
        f"latency p50 {info['latency_ms_p50']:.2f} ms, p99 {info['latency_ms_p99']:.2f} ms; wrote {args.out}"
    )
    return 0
