"""``graphmocap study``: every take of a study folder, in parallel on Dask, resumably."""

from __future__ import annotations

import argparse
import json
import math
import sys

from graphmocap.cli.common import load_settings

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``study`` subcommand."""
    p = sub.add_parser(
        "study",
        help="track every take under a folder in parallel (Dask), resumably",
        description="Track every take folder (a folder with take.yaml) under STUDY_DIR into RESULTS/<relative path>/, "
        "as `graphmocap track --out` writes it, with RESULTS/summary.csv and summary.json. Takes whose result is "
        "complete and whose inputs, method and settings are unchanged are skipped. Exit status 1 when a take failed.",
    )
    p.add_argument("study", help="study folder (searched recursively for take folders)")
    p.add_argument("--out", required=True, help="results folder")
    p.add_argument("--method", default="batch", choices=["batch", "fixed-lag", "baseline"])
    p.add_argument("--direction", default="forward", choices=["forward", "backward", "both"], help="baseline only")
    p.add_argument("--lag", type=float, default=None, help="fixed-lag window in seconds")
    p.add_argument("--config", default=None, help="solver settings YAML (default: configs/solvers/default.yaml)")
    p.add_argument(
        "--workers", type=int, default=None, help="worker processes of the embedded cluster (default: CPU cores)"
    )
    p.add_argument(
        "--scheduler", default=None, metavar="ADDRESS", help="run on an existing Dask scheduler, tcp://HOST:PORT"
    )
    p.add_argument(
        "--dashboard", type=int, default=None, metavar="PORT", help="embedded cluster: dashboard on 127.0.0.1:PORT"
    )
    p.add_argument("--force", action="store_true", help="recompute takes that are up to date")
    p.add_argument("--json", action="store_true", help="print the summary totals as JSON on the last line")
    p.set_defaults(func=run)


class _Bar:
    """One status line on stderr: takes and frames done, failures, ETA."""

    def __init__(self, stream) -> None:
        self.stream = stream

    def __call__(self, prog) -> None:
        frac = prog.takes_done / max(prog.takes_total, 1)
        eta = prog.eta_s()
        filled = int(24 * frac)
        self.stream.write(
            f"\rstudy [{'#' * filled}{'.' * (24 - filled)}] {prog.takes_done}/{prog.takes_total} takes, "
            f"{prog.frames_done:,}/{prog.frames_total:,} frames, {prog.takes_failed} failed, "
            f"eta {'?' if math.isnan(eta) else f'{eta:.0f} s'}   "
        )
        self.stream.flush()

    def close(self) -> None:
        self.stream.write("\r" + " " * 100 + "\r")
        self.stream.flush()


def run(args: argparse.Namespace) -> int:
    """Run the subcommand with the parsed ``args``; returns the exit code (1 when a take failed)."""
    from graphmocap.study import run_study

    if args.scheduler and (args.workers is not None or args.dashboard is not None):
        raise ValueError("--workers and --dashboard apply to the embedded cluster, not to --scheduler")
    bar = _Bar(sys.stderr) if sys.stderr.isatty() else None
    try:
        rep = run_study(
            args.study,
            args.out,
            method=args.method,
            settings=load_settings(args.config),
            direction=args.direction,
            lag_s=args.lag,
            workers=args.workers,
            scheduler=args.scheduler,
            dashboard=None if args.dashboard is None else f"127.0.0.1:{args.dashboard}",
            force=args.force,
            progress=bar,
        )
    except RuntimeError as exc:  # cluster and lock problems: one line like every other error
        raise ValueError(str(exc)) from None
    except KeyboardInterrupt:
        print(
            f"study interrupted: finished takes are kept in {args.out}; run the same command to resume", file=sys.stderr
        )
        raise
    finally:
        if bar is not None:
            bar.close()
    t = rep.totals
    print(
        f"study: {t['takes']} takes ({t['takes_computed']} computed, {t['takes_up_to_date']} up to date), "
        f"{t['takes_failed']} failed; {t['bodies']} bodies, {t['frames']:,} frames "
        f"({t['frames_solved']:,} solved, {t['frames_extrapolated']:,} extrapolated, {t['frames_predicted']:,} predicted, "
        f"{t['frames_failed']:,} failed); {t['wall_s']:.1f} s on {t['workers']} workers; summary: {args.out}/summary.csv"
    )
    failed = list(dict.fromkeys((r["take"], r["error"]) for r in rep.rows if r["status"] == "failed"))
    for take, error in failed[:20]:
        print(f"  failed {take}: {error}")
    if len(failed) > 20:
        print(f"  ... {len(failed) - 20} more in summary.csv")
    if args.json:
        print(json.dumps(t))
    return 1 if t["takes_failed"] else 0
