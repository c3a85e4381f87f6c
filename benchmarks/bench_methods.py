"""Side-by-side speed of the three methods in one run (same machine state, same kind of take).

    python benchmarks/bench_methods.py [--cameras 12 40] [--markers 6] [--json]

For each camera count: baseline (frames/s, ratio to the document's 10,000 frames/s), fixed-lag
(per-frame update latency mean/p50/p99, with and without the lagged marginal covariance), batch
(seconds for 10,000 frames), and the ratios between them. Uses ``graphmocap.tools.bench.run_bench``.
"""

from __future__ import annotations

import argparse
import json

from graphmocap.tools.bench import run_bench


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cameras", type=int, nargs="+", default=[12, 40])
    p.add_argument("--markers", type=int, default=6)
    p.add_argument("--baseline-frames", type=int, default=20000)
    p.add_argument("--fixed-lag-frames", type=int, default=3000)
    p.add_argument("--batch-frames", type=int, default=10000)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    rows = []
    run_bench("baseline", cameras=6, markers=4, frames=200)  # load the compiled kernels once
    for cams in args.cameras:
        base = run_bench("baseline", cameras=cams, markers=args.markers, frames=args.baseline_frames)
        fl = run_bench("fixed-lag", cameras=cams, markers=args.markers, frames=args.fixed_lag_frames)
        flc = run_bench("fixed-lag", cameras=cams, markers=args.markers, frames=args.fixed_lag_frames, covariance=True)
        bt = run_bench("batch", cameras=cams, markers=args.markers, frames=args.batch_frames)
        rows.append({"cameras": cams, "baseline": base, "fixed-lag": fl, "fixed-lag+cov": flc, "batch": bt})
        print(f"\n{cams} cameras x {args.markers} markers ({base['planes_per_frame']:.0f} planes/frame)")
        print(
            f"  baseline   {base['frames_per_second']:>10,.0f} frames/s  ({base['ratio_to_10k']:.1f}x the document's "
            f"10,000)  RMSE {base['rmse_translation_mm']:.4f} mm"
        )
        for name, r in (("fixed-lag", fl), ("+ cov", flc)):
            print(
                f"  {name:<10} {r['frames_per_second']:>10,.0f} frames/s  update mean {r['latency_ms_mean']:.3f} ms, "
                f"p50 {r['latency_ms_p50']:.3f}, p99 {r['latency_ms_p99']:.3f}  RMSE {r['rmse_translation_mm']:.4f} mm"
            )
        print(
            f"  batch      {bt['frames_per_second']:>10,.0f} frames/s  ({bt['seconds']:.2f} s for {bt['frames']} frames)"
            f"  RMSE {bt['rmse_translation_mm']:.4f} mm"
        )
        print(
            f"  ratios: baseline/fixed-lag speed {base['frames_per_second'] / fl['frames_per_second']:.0f}x, "
            f"baseline/batch {base['frames_per_second'] / bt['frames_per_second']:.0f}x; "
            f"RMSE fixed-lag/baseline {fl['rmse_translation_mm'] / base['rmse_translation_mm']:.3f}, "
            f"batch/baseline {bt['rmse_translation_mm'] / base['rmse_translation_mm']:.3f}"
        )
    if args.json:
        print(json.dumps(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
