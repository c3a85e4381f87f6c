"""Side-by-side speed of the methods in one run, the engine's old and new path next to each other.

    python benchmarks/bench_methods.py [--cameras 12 40] [--markers 6] [--bodies 8] [--only batch] [--json]

For each camera count: baseline (frames/s, ratio to the document's 10,000 frames/s); fixed-lag old and
new (per-frame update mean/p50/p99/max ms, body-frames/s wall-clock and CPU time, the time split in
Newton start / factor building / GTSAM update / lagged covariance), without and with the lagged
covariance; batch old, perframe and new (seconds for 10,000 frames, split init/graph/solve/marginals/output;
"perframe" = the new engine with its initialisation and output run frame by frame from Python, the code before
the whole-take passes); and
``--bodies`` bodies tracked in one process by the new engine. "old" = ``compressed_factors`` and
``chain_window`` off: every frame one stacked ``CustomFactor`` under ``IncrementalFixedLagSmoother``
and the Python Gauss–Newton batch — the engine before this change, in the same process and machine
state. Uses ``graphmocap.tools.bench.run_bench``.
"""

from __future__ import annotations

import argparse
import json

from graphmocap.tools.bench import run_bench


def _fl_line(name: str, r: dict) -> str:
    sp = r["split_ms_p50"]
    return (
        f"  {name:<16} mean {r['latency_ms_mean']:.3f} p50 {r['latency_ms_p50']:.3f} p99 {r['latency_ms_p99']:.3f} "
        f"max {r['latency_ms_max']:.2f} ms | {r['body_frames_per_second']:>6,.0f} body-frames/s "
        f"(CPU {r['cpu_body_frames_per_second']:>6,.0f}) | split p50 newton {sp['newton']:.3f} factors {sp['factors']:.3f} "
        f"gtsam {sp['gtsam_update']:.3f} cov {sp['covariance']:.3f} | RMSE {r['rmse_translation_mm']:.4f} mm"
    )


def _bt_line(name: str, r: dict) -> str:
    sp = r["split_s"]
    return (
        f"  {name:<16} {r['seconds']:6.2f} s for {r['frames']} frames ({r['solver']}) | init {sp['init']:.2f} "
        f"graph {sp['graph']:.2f} solve {sp['solve']:.2f} marginals {sp['marginals']:.2f} output {sp['output']:.2f} s"
        f" | RMSE {r['rmse_translation_mm']:.4f} mm"
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cameras", type=int, nargs="+", default=[12, 40])
    p.add_argument("--markers", type=int, default=6)
    p.add_argument("--baseline-frames", type=int, default=20000)
    p.add_argument("--fixed-lag-frames", type=int, default=3000)
    p.add_argument("--batch-frames", type=int, default=10000)
    p.add_argument("--bodies", type=int, default=8, help="bodies in one process for the many-bodies run (0: skip)")
    p.add_argument("--bodies-frames", type=int, default=1500)
    p.add_argument("--only", choices=["all", "batch"], default="all", help="batch: only the batch rows")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    rows = []
    run_bench("baseline", cameras=6, markers=4, frames=200)  # load the compiled kernels once
    run_bench("fixed-lag", cameras=6, markers=4, frames=60, covariance=True)
    for cams in args.cameras:
        kw = {"cameras": cams, "markers": args.markers}
        row: dict = {"cameras": cams}
        every = args.only == "all"
        if every:
            row["baseline"] = run_bench("baseline", frames=args.baseline_frames, **kw)
            for variant in ("old", "new"):
                for cov in (False, True):
                    row[f"fixed-lag {variant}{' +cov' if cov else ''}"] = run_bench(
                        "fixed-lag", frames=args.fixed_lag_frames, covariance=cov, variant=variant, **kw
                    )
        for variant in ("old", "perframe", "new"):
            for cov in (False, True):
                row[f"batch {variant}{' +cov' if cov else ''}"] = run_bench(
                    "batch", frames=args.batch_frames, covariance=cov, variant=variant, **kw
                )
        if args.bodies and every:
            for cov in (False, True):
                row[f"{args.bodies} bodies{' +cov' if cov else ''}"] = run_bench(
                    "fixed-lag", frames=args.bodies_frames, covariance=cov, bodies=args.bodies, **kw
                )
        rows.append(row)
        planes = row["batch new"]["planes_per_frame"]
        print(f"\n{cams} cameras x {args.markers} markers ({planes:.0f} planes/frame)")
        if every:
            base = row["baseline"]
            print(
                f"  baseline         {base['frames_per_second']:>10,.0f} frames/s  ({base['ratio_to_10k']:.1f}x the "
                f"document's 10,000)  RMSE {base['rmse_translation_mm']:.4f} mm"
            )
        for name, r in row.items():
            if name.startswith("fixed-lag") or "bodies" in name:
                print(_fl_line(name, r))
        for name, r in row.items():
            if name.startswith("batch"):
                print(_bt_line(name, r))
        for cov in ("", " +cov"):
            if every:
                o, n = row[f"fixed-lag old{cov}"], row[f"fixed-lag new{cov}"]
                print(
                    f"  ratios new/old fixed-lag{cov}: mean {n['latency_ms_mean'] / o['latency_ms_mean']:.2f}, "
                    f"p50 {n['latency_ms_p50'] / o['latency_ms_p50']:.2f}, "
                    f"p99 {n['latency_ms_p99'] / o['latency_ms_p99']:.2f}, "
                    f"CPU body-frames/s {n['cpu_body_frames_per_second'] / o['cpu_body_frames_per_second']:.2f}x"
                )
            ob, pb, nb = row[f"batch old{cov}"], row[f"batch perframe{cov}"], row[f"batch new{cov}"]
            print(
                f"  ratio batch{cov}: new/old {nb['seconds'] / ob['seconds']:.2f}, "
                f"new/perframe {nb['seconds'] / pb['seconds']:.2f}"
            )
    if args.json:
        print(json.dumps(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
