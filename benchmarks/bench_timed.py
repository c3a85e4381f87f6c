"""Timed planes (issue 21): speed and accuracy of ``smoother.timed_planes`` exact vs compressed, side by side.

Speed (one process, the two paths and the simultaneous take in ONE run, so the ratios share the machine's load)::

    python benchmarks/bench_timed.py speed --method fixed-lag --frames 3000
    python benchmarks/bench_timed.py speed --method batch --frames 3000
    python benchmarks/bench_timed.py speed --method batch --frames 10000 --paths compressed

Accuracy (RMSE against the simulated truth, both smoothers, both paths, on the shipped strobed scenarios;
``real_optotrak`` only when its recording is found, see ``graphmocap.io.scenario``)::

    python benchmarks/bench_timed.py accuracy [--frames N]

Why the fixed-lag paths differ (one cause at a time, the same q in every run: the compressed batch's estimate)::

    python benchmarks/bench_timed.py causes --scenarios strobed_24,optotrak_strobed

Each prints one JSON object per line.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

SCENARIOS = ("strobed_24", "optotrak_strobed", "real_optotrak", "strobed_24:irregular", "wrong_ids:strobed")


def _take(name: str, frames: int | None):
    from graphmocap.io.scenario import load_scenario, simulate_scenario

    base, _, timing = name.partition(":")
    sc = load_scenario(f"scenarios/{base}.yaml")
    if timing:
        sc["strobe"] = "irregular" if timing == "irregular" else True
    if frames:
        sc["duration_s"], sc["frames"] = None, int(frames)
    return simulate_scenario(sc)


def accuracy(
    frames: int | None,
    scenarios: tuple[str, ...],
    same_q: bool = False,
    methods: tuple[str, ...] = ("fixed-lag", "batch"),
) -> None:
    """RMSE, CRLB ratios and the two paths' std ratio per scenario and smoother. ``same_q``: both paths with the
    motion-prior PSD the exact path estimated (``q: auto`` estimates it from the per-frame starts, which the
    compressed path composes: a different q, and so different answers, on takes whose strobing is large)."""
    from graphmocap.core.crlb import frame_crlb
    from graphmocap.core.metrics import crlb_ratio_stats, summarize
    from graphmocap.tools.track import run_method

    for name in scenarios:
        try:
            take = _take(name, frames)
        except Exception as exc:  # (real_optotrak without its recording)
            print(json.dumps({"scenario": name, "skipped": str(exc)}))
            continue
        body = take.bodies[0].name
        bound = frame_crlb(take, body)["translation_m"]
        for method in methods:
            out = {}
            settings: dict = {}
            for path in ("exact", "compressed"):
                if path == "exact" and name.endswith(":irregular") and take.n_frames > 600:
                    continue  # (the exact path on irregular times: minutes per 1000 frames)
                t0 = time.perf_counter()
                res = run_method(take, method, {"smoother": {"timed_planes": path, **settings}})
                if same_q and path == "exact":
                    q = (res.info.get("q") or {}).get(body)
                    if q is None:  # (fixed-lag's info has no q: estimate it as the batch does)
                        q = run_method(take, "batch", {"smoother": {"timed_planes": "exact"}}).info["q"][body]
                    settings = {"q_rotation": float(q[0]), "q_translation": float(q[1])}
                secs = time.perf_counter() - t0
                tr = res.tracks[body]
                s = summarize(tr, take.truth[body])
                row = {
                    "scenario": name,
                    "frames": take.n_frames,
                    "method": method,
                    "timed_planes": path,
                    "seconds": secs,
                    "rmse_translation_mm": s["rmse_translation_mm"],
                    "rmse_rotation_deg": s.get("rmse_rotation_deg"),
                    "solver": (res.info.get("solver") or {}).get(body),
                    "q": (res.info.get("q") or {}).get(body) or ([settings[k] for k in sorted(settings)] or None),
                    "same_q": same_q,
                    **{
                        k: v
                        for k, v in crlb_ratio_stats(tr, take.truth[body], bound).items()
                        if k in ("crlb_ratio_median", "crlb_ratio_p99", "crlb_ratio_max")
                    },
                }
                out[path] = tr
                print(json.dumps(row), flush=True)
            if len(out) == 2 and np.isfinite(out["exact"].std).any():
                ratio = out["compressed"].std / out["exact"].std  # per-frame std, both paths
                print(
                    json.dumps(
                        {
                            "scenario": name,
                            "method": method,
                            "std_ratio_median": np.nanmedian(ratio, axis=0).tolist(),
                            "std_ratio_p99_abs_dev": float(np.nanpercentile(np.abs(ratio - 1), 99)),
                            "position_diff_rms_mm": float(
                                1e3 * np.sqrt(np.nanmean((out["compressed"].position - out["exact"].position) ** 2))
                            ),
                        }
                    ),
                    flush=True,
                )


#: ``causes``: (name, timed_planes, kernel or None for the default, relinearise every update, IRLS information)
CAUSES = (
    ("exact", "exact", None, False, True),
    ("exact, relinearised every update", "exact", None, True, True),
    ("compressed (IRLS information)", "compressed", None, False, True),
    ("compressed (rho'' information, round 3)", "compressed", None, False, False),
    ("exact, kernel none", "exact", "none", False, True),
    ("exact, kernel none, relinearised every update", "exact", "none", True, True),
    ("compressed, kernel none", "compressed", "none", False, True),
)


def causes(frames: int | None, scenarios: tuple[str, ...]) -> None:
    """Fixed-lag RMSE (translation, rotation) of the exact and compressed paths with one cause changed at a time:
    iSAM2's relinearisation (threshold 1e-9 instead of 0.01 / 0.1: every state relinearised at every update), the
    information of the compressed Gaussian (IRLS weights or the curvature ``ρ″``), the kernel (``none``: both are
    1). Every run with the same q (the compressed batch's estimate of the take)."""
    from dataclasses import replace

    import graphmocap.engine.fixed_lag.tracker as tracker
    from graphmocap.core.metrics import summarize
    from graphmocap.engine.batch import track_batch
    from graphmocap.engine.config import SmootherConfig
    from graphmocap.engine.fixed_lag import track_fixed_lag

    default_irls = tracker.TIMED_IRLS
    for name in scenarios:
        take = _take(name, frames)
        body = take.bodies[0].name
        q = track_batch(take, SmootherConfig()).info["q"][body]
        base = SmootherConfig(q_rotation=float(q[0]), q_translation=float(q[1]))
        for label, path, kernel, relin, irls in CAUSES:
            cfg = replace(base, timed_planes=path)
            if kernel is not None:
                cfg = replace(cfg, kernel=kernel)
            if relin:
                cfg = replace(cfg, relinearize_threshold=1e-9, relinearize_threshold_velocity=1e-9)
            tracker.TIMED_IRLS = irls
            try:
                t0 = time.perf_counter()
                res = track_fixed_lag(take, cfg)
                secs = time.perf_counter() - t0
            finally:
                tracker.TIMED_IRLS = default_irls
            s = summarize(res.tracks[body], take.truth[body])
            row = {
                "scenario": name,
                "frames": take.n_frames,
                "variant": label,
                "q": list(map(float, q)),
                "rmse_translation_mm": s["rmse_translation_mm"],
                "rmse_rotation_deg": s.get("rmse_rotation_deg"),
                "seconds": secs,
            }
            print(json.dumps(row), flush=True)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="what", required=True)
    sp = sub.add_parser("speed")
    sp.add_argument("--method", default="fixed-lag", choices=["fixed-lag", "batch"])
    sp.add_argument("--frames", type=int, default=None)
    sp.add_argument("--irregular", action="store_true")
    sp.add_argument("--covariance", action="store_true")
    sp.add_argument("--paths", default="exact,compressed")
    ap = sub.add_parser("accuracy")
    ap.add_argument("--frames", type=int, default=None)
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    ap.add_argument("--same-q", action="store_true", help="both paths with the exact path's estimated q")
    ap.add_argument("--methods", default="fixed-lag,batch")
    cp = sub.add_parser("causes")
    cp.add_argument("--frames", type=int, default=None)
    cp.add_argument("--scenarios", default="strobed_24,optotrak_strobed")
    args = p.parse_args(argv)
    if args.what == "speed":
        from graphmocap.tools.bench import run_timed_bench

        rep = run_timed_bench(
            args.method, args.frames, args.irregular, covariance=args.covariance, paths=tuple(args.paths.split(","))
        )
        for r in rep.pop("runs"):
            print(json.dumps({**rep, **r}), flush=True)
    elif args.what == "causes":
        causes(args.frames, tuple(args.scenarios.split(",")))
    else:
        accuracy(args.frames, tuple(args.scenarios.split(",")), args.same_q, tuple(args.methods.split(",")))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
