"""``graphmocap bench --method M``: speed of a method on a simulated take held in memory."""

from __future__ import annotations

import argparse
import json

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``graphmocap bench`` to the subcommands."""
    p = sub.add_parser("bench", help="speed of a method on a simulated take held in memory")
    p.add_argument("--method", default="baseline", choices=["baseline", "fixed-lag", "batch"])
    p.add_argument("--cameras", type=int, default=12)
    p.add_argument("--markers", type=int, default=6)
    p.add_argument(
        "--frames", type=int, default=None, help="default: 20000 (baseline), 3000 (fixed-lag), 10000 (batch)"
    )
    p.add_argument("--lag", type=float, default=0.1, help="fixed-lag window (s)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--bodies", type=int, default=1, help="fixed-lag: independent bodies tracked in one process")
    p.add_argument("--covariance", action="store_true", help="smoothers: compute the marginal covariances too")
    p.add_argument(
        "--variant",
        default="new",
        choices=["new", "perframe", "old"],
        help="old: compressed factors and the chain window off; perframe (batch): the initialisation and output "
        "frame by frame from Python",
    )
    p.add_argument(
        "--strobe",
        action="store_true",
        help="smoothers: time the shipped strobed_24 take against the same take measured simultaneously, with "
        "smoother.timed_planes exact and compressed side by side (--cameras/--markers/--variant do not apply)",
    )
    p.add_argument("--irregular", action="store_true", help="with --strobe: also every plane at its own time")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the subcommand with the parsed ``args``; returns the exit code."""
    from graphmocap.cli.common import CliError
    from graphmocap.tools.bench import run_bench

    if args.bodies < 1:
        raise CliError(f"--bodies must be at least 1, got {args.bodies}")
    if args.irregular and not args.strobe:
        raise CliError("--irregular needs --strobe")
    if args.strobe:
        return _run_timed(args)
    rep = run_bench(
        args.method,
        cameras=args.cameras,
        markers=args.markers,
        frames=args.frames,
        lag_s=args.lag,
        seed=args.seed,
        covariance=args.covariance,
        bodies=args.bodies,
        variant=args.variant,
    )
    line = (
        f"{rep['method']}: {rep['frames']} frames, {rep['planes_per_frame']:.1f} planes/frame: "
        f"{rep['frames_per_second']:,.0f} frames/s ({rep['frames_per_second'] / 10000:.2f}x the document's 10,000 frames/s)"
    )
    if "latency_ms_p50" in rep:
        line = (
            f"{rep['method']} ({rep['variant']}): {rep['bodies']} bodies x {rep['frames']} frames, "
            f"{rep['planes_per_frame']:.1f} planes/frame: {rep['body_frames_per_second']:,.0f} body-frames/s "
            f"(CPU time: {rep['cpu_body_frames_per_second']:,.0f}); update ms mean {rep['latency_ms_mean']:.3f}, "
            f"p50 {rep['latency_ms_p50']:.3f}, p99 {rep['latency_ms_p99']:.3f}, max {rep['latency_ms_max']:.3f}; "
            "split ms (median) " + ", ".join(f"{k} {v:.3f}" for k, v in rep["split_ms_p50"].items())
        )
    elif "split_s" in rep:
        line += f" ({rep['solver']}; " + ", ".join(f"{k} {v:.2f} s" for k, v in rep["split_s"].items()) + ")"
    print(line)
    if args.json:
        print(json.dumps(rep))
    return 0


def _run_timed(args: argparse.Namespace) -> int:
    """``bench --strobe``: the timed-planes table (:func:`graphmocap.tools.bench.run_timed_bench`)."""
    from graphmocap.cli.common import CliError
    from graphmocap.tools.bench import run_timed_bench

    if args.method not in ("fixed-lag", "batch"):
        raise CliError(f"--strobe times the smoothers (--method fixed-lag or batch), not {args.method}")
    rep = run_timed_bench(args.method, args.frames, args.irregular, args.lag, args.covariance)
    print(
        f"{rep['method']}: {rep['frames']} frames of {rep['scenario']}, {rep['planes_per_frame']:.1f} planes/frame"
        " (ratios: to the simultaneous take)"
    )
    for r in rep["runs"]:
        line = (
            f"  {r['timing']:<12} timed_planes={r['timed_planes']:<10} {r['seconds']:7.2f} s "
            f"({r['ratio_to_simultaneous']:.2f}x), RMSE {r['rmse_translation_mm']:.5f} mm"
        )
        if "latency_ms_mean" in r:
            line += (
                f"; update ms mean {r['latency_ms_mean']:.3f} ({r['latency_mean_ratio']:.2f}x), "
                f"p99 {r['latency_ms_p99']:.3f} ({r['latency_p99_ratio']:.2f}x)"
            )
        else:
            line += f"; solver {r['solver']}"
        print(line)
    if args.json:
        print(json.dumps(rep))
    return 0
