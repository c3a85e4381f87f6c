"""Batch accuracy per kernel and final stage, on the shipped scenarios' takes (sequential; minutes).

    python benchmarks/batch_kernels.py [--takes /tmp/acc] [--scenarios clean,wrong_ids,...] [--out rows.jsonl]

For each scenario ``NAME`` the take ``TAKES/take-NAME`` (simulated from ``configs/scenarios/NAME.yaml`` when
absent) is tracked by batch (``covariance: false``) with ``kernel: none`` and with every robust kernel, with
``final_least_squares`` on (the default: robust stage, data snooping, least squares on the accepted planes) and
off (the robust M-estimate). Prints one line per run (translation RMSE over every frame with an estimate,
iterations over all stages, converged, planes the test rejected) and, at the end, the per-scenario table of
the README ("Batch stages"). Accuracy only: the times printed are one run each, not a benchmark.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import time
from pathlib import Path

from graphmocap.core.metrics import summarize
from graphmocap.engine.batch import track_batch
from graphmocap.engine.config import KERNELS, SmootherConfig
from graphmocap.io.take_io import read_take

SCENARIOS = (
    "clean,noise_free,wrong_ids,default,spin_fast,real_box,real_wheel,real_optotrak,optotrak_strobed,"
    "real_walking_knee,real_wheel_full,strobed_24"
)


def runs(take_dir: Path, name: str):
    """Every (kernel, final stage) run on one take: dicts with the figures of each body."""
    take = read_take(take_dir)
    for kernel in KERNELS:
        for final in (True,) if kernel == "none" else (True, False):
            t0 = time.perf_counter()
            res = track_batch(take, SmootherConfig(kernel=kernel, covariance=False, final_least_squares=final))
            secs = time.perf_counter() - t0
            for b in take.bodies:
                yield {
                    "take": name, "body": b.name, "kernel": kernel, "final_ls": final,
                    "rmse": summarize(res.tracks[b.name], take.truth[b.name])["rmse_translation_mm"],
                    "it": res.info["iterations"][b.name], "conv": res.info["converged"][b.name],
                    "rejected": res.info.get("planes_rejected_by_test", {}).get(b.name), "secs": round(secs, 2),
                }  # fmt: skip


def _ratio(a: float, b: float) -> str:
    return f"{a / b:.4f}" if b > 1e-12 else "="


def table(rows: list[dict]) -> str:
    """The per-scenario table of docs/results.md (Cauchy before/after against kernel none; iterations of every kernel)."""
    d = {(r["take"], r["body"], r["kernel"], r["final_ls"]): r for r in rows}
    out = [
        "| take: body | `kernel: none` | Cauchy before | Cauchy after | after / none | after / before | planes rejected "
        "| iterations after: " + " / ".join(KERNELS) + " |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for take, body in dict.fromkeys((r["take"], r["body"]) for r in rows):
        n, c0, c1 = (d[(take, body, "none", True)], d[(take, body, "cauchy", False)], d[(take, body, "cauchy", True)])
        its = " / ".join(
            f"{d[(take, body, k, True)]['it']}{'' if d[(take, body, k, True)]['conv'] else ' (cap)'}" for k in KERNELS
        )
        out.append(
            f"| {take}: {body} | {n['rmse']:.6g} | {c0['rmse']:.6g} | {c1['rmse']:.6g} | {_ratio(c1['rmse'], n['rmse'])} "
            f"| {_ratio(c1['rmse'], c0['rmse'])} | {c1['rejected']} | {its} |"
        )
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--takes", default="/tmp/acc", help="folder of the takes take-NAME")
    ap.add_argument("--scenarios", default=SCENARIOS)
    ap.add_argument("--out", help="also append every row to this JSON-lines file")
    args = ap.parse_args()
    rows = []
    for name in args.scenarios.split(","):
        take_dir = Path(args.takes) / f"take-{name}"
        if not take_dir.exists():
            cmd = ["graphmocap", "simulate", str(take_dir), "--scenario", f"scenarios/{name}.yaml"]
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        for row in runs(take_dir, name):
            rows.append(row)
            print(json.dumps(row), flush=True)
            if args.out:
                with open(args.out, "a") as f:
                    print(json.dumps(row), file=f)
    print(table(rows))


if __name__ == "__main__":
    main()
