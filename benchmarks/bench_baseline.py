"""Speed of the baseline method on one core (not a test).

Run: ``python benchmarks/bench_baseline.py``. Targets: >= 100,000 frames/s for 12 cameras × 6
markers (72 planes/frame) and >= 10,000 frames/s at 40 cameras (240 planes/frame); the document reports
10,000 time steps in under a second.
"""

from __future__ import annotations

import argparse

from graphmocap.tools.bench import run_bench


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=20000)
    ap.add_argument("--repeat", type=int, default=3, help="best of N runs (the machine may be shared)")
    args = ap.parse_args()
    for cameras, target in ((12, 100_000), (40, 10_000)):
        runs = [run_bench("baseline", cameras, 6, args.frames, seed=k) for k in range(args.repeat)]
        best = max(runs, key=lambda r: r["frames_per_second"])
        print(
            f"{cameras:2d} cameras x 6 markers ({best['planes_per_frame']:.0f} planes/frame), {best['frames']} frames, "
            f"{best['backend']}: {best['frames_per_second']:,.0f} frames/s "
            f"(x{best['ratio_to_10k']:.1f} the document's 10,000/s; target {target:,}: "
            f"{'met' if best['frames_per_second'] >= target else 'MISSED'}); "
            f"mean Newton iterations {best['mean_iterations']:.2f}, solved {best['solved_fraction']:.1%}"
        )


if __name__ == "__main__":
    main()
