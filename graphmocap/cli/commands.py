"""Subcommands beyond simulate/info: track, evaluate, bench (each a thin adapter)."""

from __future__ import annotations

import argparse
import json

__all__ = ["register"]


def _load_settings(path: str | None) -> dict:
    from graphmocap.io.solver_config import load_solver_config

    return load_solver_config(path)


# ---------------------------------------------------------------------------- track
def _add_track(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("track", help="track the bodies of a take")
    p.add_argument("take", help="take folder")
    p.add_argument("--method", default="fixed-lag", choices=["baseline", "fixed-lag", "batch"])
    p.add_argument("--direction", default="forward", choices=["forward", "backward", "both"], help="baseline only")
    p.add_argument("--lag", type=float, default=None, help="fixed-lag window in seconds")
    p.add_argument("--config", default=None, help="solver settings YAML (default: configs/solvers/default.yaml)")
    p.add_argument("--out", required=True, help="result folder")
    p.set_defaults(func=_cmd_track)


def _cmd_track(args: argparse.Namespace) -> int:
    from graphmocap.cli.progress import progress_bar
    from graphmocap.io.results import write_result
    from graphmocap.io.take_io import read_take
    from graphmocap.tools.track import run_method

    take = read_take(args.take)
    settings = _load_settings(args.config)
    total = take.n_frames * max(1, len(take.bodies))
    with progress_bar(total, f"{args.method}") as bar:
        result = run_method(take, args.method, settings, direction=args.direction, lag_s=args.lag, progress=bar)
    write_result(result, args.out, take)
    n_failed = {name: int((t.status == "failed").sum()) for name, t in result.tracks.items()}
    fps = take.n_frames / result.seconds if result.seconds > 0 else float("nan")
    print(f"{args.method}: {take.n_frames} frames in {result.seconds:.2f} s ({fps:,.0f} frames/s); wrote {args.out}")
    for name, nf in n_failed.items():
        print(f"  {name}: {nf} failed frames")
    return 0


# ---------------------------------------------------------------------------- evaluate
def _add_evaluate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("evaluate", help="compare a result folder with the take's truth")
    p.add_argument("result", help="result folder written by `graphmocap track`")
    p.add_argument("take", help="take folder with truth/<body>.tum")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_evaluate)


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from graphmocap.io.results import read_result
    from graphmocap.io.take_io import read_take
    from graphmocap.tools.evaluate import evaluate_result

    take = read_take(args.take)
    if not take.truth:
        raise ValueError(f"{args.take}: no truth/<body>.tum files to evaluate against")
    result = read_result(args.result)[0]
    report = evaluate_result(result, take.truth, take)
    keys = (
        "rmse_translation_mm",
        "rmse_rotation_deg",
        "p95_translation_mm",
        "max_translation_mm",
        "failed_frames",
        "frames",
    )
    if args.json:
        print(json.dumps({"bodies": {n: {k: v[k] for k in keys} | v for n, v in report["bodies"].items()}}))
        return 0
    print(
        f"{'body':<16}{'RMSE mm':>10}{'median':>10}{'p95 mm':>10}{'max mm':>10}{'RMSE deg':>10}{'failed':>8}{'frames':>8}"
    )
    for name, s in report["bodies"].items():
        print(
            f"{name:<16}{s['rmse_translation_mm']:>10.4f}{s['median_translation_mm']:>10.4f}"
            f"{s['p95_translation_mm']:>10.4f}{s['max_translation_mm']:>10.4f}{s['rmse_rotation_deg']:>10.5f}"
            f"{s['failed_frames']:>8d}{s['frames']:>8d}"
        )
    return 0


# ---------------------------------------------------------------------------- bench
def _add_bench(sub: argparse._SubParsersAction) -> None:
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
        "--variant", default="new", choices=["new", "old"], help="old: compressed factors and the chain window off"
    )
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_bench)


def _cmd_bench(args: argparse.Namespace) -> int:
    from graphmocap.cli.main import CliError
    from graphmocap.tools.bench import run_bench

    if args.bodies < 1:
        raise CliError(f"--bodies must be at least 1, got {args.bodies}")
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
            "split ms " + ", ".join(f"{k} {v:.3f}" for k, v in rep["split_ms"].items())
        )
    print(line)
    if args.json:
        print(json.dumps(rep))
    return 0


# ---------------------------------------------------------------------------- compare / demo
def _add_compare(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("compare", help="run several methods on a take and tabulate accuracy and speed")
    p.add_argument("take", help="take folder (with truth/ for accuracy figures)")
    p.add_argument("--methods", default="baseline,fixed-lag,batch", help="comma-separated methods")
    p.add_argument("--lag", type=float, default=None, help="fixed-lag window in seconds")
    p.add_argument("--config", default=None, help="solver settings YAML")
    p.add_argument("--json", action="store_true", help="print the JSON report only")
    p.add_argument("--plot", default=None, help="write the comparison figure to this PNG")
    p.set_defaults(func=_cmd_compare)


def _methods(text: str) -> list[str]:
    from graphmocap.tools.track import METHODS

    ms = [m.strip() for m in text.split(",") if m.strip()]
    bad = [m for m in ms if m not in METHODS]
    if bad or not ms:
        raise ValueError(f"unknown method(s) {', '.join(bad) or '(none)'}; choose from {', '.join(METHODS)}")
    return ms


def _run_compare(take, methods, settings, lag, name, quiet):
    from graphmocap.cli.progress import progress_bar
    from graphmocap.tools.compare import compare

    total = take.n_frames * max(1, len(take.bodies)) * len(methods)
    with progress_bar(total, "compare", enabled=False if quiet else None) as bar:
        return compare(take, methods, settings, lag_s=lag, name=name, progress=lambda m, n: bar(n))


def _cmd_compare(args: argparse.Namespace) -> int:
    from graphmocap.io.take_io import read_take

    take = read_take(args.take)
    comp = _run_compare(take, _methods(args.methods), _load_settings(args.config), args.lag, args.take, args.json)
    _emit_comparison(take, comp, args.json, args.plot)
    return 0


def _emit_comparison(take, comp, as_json: bool, plot: str | None) -> None:
    from graphmocap.tools.report import comparison_table

    if plot:
        from graphmocap.plots import plot_comparison

        plot_comparison(take, comp, plot)
    if as_json:
        print(json.dumps(comp.to_json(), allow_nan=True))
        return
    print(comparison_table(comp.to_json()))
    if plot:
        print(f"plot: {plot}")


def _add_demo(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="simulate the default scenario and compare the methods on it")
    p.add_argument("--scenario", default="scenarios/default.yaml", help="scenario YAML (default: the shipped default)")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--methods", default="baseline,fixed-lag,batch")
    p.add_argument("--plot", default="graphmocap-demo.png", help="comparison figure (PNG)")
    p.add_argument("--out", default=None, help="keep the simulated take in this folder (default: a temporary one)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_demo)


def _cmd_demo(args: argparse.Namespace) -> int:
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
        comp = _run_compare(take, _methods(args.methods), _load_settings(None), None, str(args.scenario), args.json)
        _emit_comparison(take, comp, args.json, args.plot)
    return 0


# ---------------------------------------------------------------------------- sweep
def _add_sweep(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sweep", help="accuracy versus number of cameras (the document's Fig. 4)")
    p.add_argument("--cameras", default="4,8,12,20,40", help="comma-separated camera counts")
    p.add_argument("--scenario", default="scenarios/clean.yaml")
    p.add_argument("--methods", default="baseline,fixed-lag,batch")
    p.add_argument("--frames", type=int, default=None, help="shorten each simulated take to this many frames")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--plot", default=None, help="write the figure to this PNG")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_sweep)


def _cmd_sweep(args: argparse.Namespace) -> int:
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
        _methods(args.methods),
        _load_settings(None),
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


# ---------------------------------------------------------------------------- export
def _add_export(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="export a result folder as C3D, TUM or CSV")
    p.add_argument("result", help="result folder written by `graphmocap track`")
    p.add_argument("--format", required=True, choices=["c3d", "tum", "csv"])
    p.add_argument("--out", required=True, help="output file (or folder for TUM with several bodies)")
    p.set_defaults(func=_cmd_export)


def _cmd_export(args: argparse.Namespace) -> int:
    from graphmocap.io.export import export_result

    written = export_result(args.result, args.format, args.out)
    for w in written if isinstance(written, list | tuple) else [written]:
        print(f"wrote {w}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add this module's subcommands to the top-level parser."""
    _add_track(sub)
    _add_evaluate(sub)
    _add_bench(sub)
    _add_compare(sub)
    _add_demo(sub)
    _add_sweep(sub)
    _add_export(sub)
    from graphmocap.cli import live, replay

    replay.register(sub)
    live.register(sub)
    from graphmocap.cli import study

    study.register(sub)
