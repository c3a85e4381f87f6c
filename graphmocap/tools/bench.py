"""Speed benchmarks on a simulated take held in memory (``graphmocap bench``).

Every method runs on the same kind of take (:func:`graphmocap.sim.ring.ring_take`: a ring of
``cameras`` linear cameras, one body of ``markers`` markers, every camera sees every marker, so about
``cameras × markers`` planes per frame). The figures are wall-clock, one process, one thread.
"""

from __future__ import annotations

import numpy as np

from graphmocap.baseline.bench import bench_baseline
from graphmocap.sim.ring import ring_take

__all__ = ["run_bench", "DEFAULT_FRAMES"]

DEFAULT_FRAMES = {"baseline": 20000, "fixed-lag": 3000, "batch": 10000}


def run_bench(
    method: str,
    cameras: int = 12,
    markers: int = 6,
    frames: int | None = None,
    lag_s: float = 0.1,
    seed: int = 0,
    rate_hz: float = 300.0,
    covariance: bool = False,
) -> dict:
    """Time one method.

    Returns
    -------
    dict with ``method``, ``planes_per_frame``, ``frames``, ``frames_per_second``, ``seconds``,
    ``ratio_to_10k``; fixed-lag adds ``latency_ms_p50``, ``latency_ms_p99``, ``latency_ms_mean`` and
    ``latency_ms_max`` (per-frame update time), all methods add ``rmse_translation_mm``.
    """
    n = int(frames or DEFAULT_FRAMES.get(method, 3000))
    rng = np.random.default_rng(seed)
    if method == "baseline":
        rep = bench_baseline(cameras, markers, n, rng)
        rep["backend"] = rep.pop("method")
        rep["method"] = "baseline"
        return rep
    from graphmocap.core.metrics import summarize
    from graphmocap.engine.config import SmootherConfig

    take = ring_take(cameras, markers, n, rng, rate_hz=rate_hz)
    cfg = SmootherConfig(lag_s=lag_s, covariance=covariance)
    if method == "fixed-lag":
        from graphmocap.engine.fixed_lag import track_fixed_lag

        res = track_fixed_lag(take, cfg)
    elif method == "batch":
        from graphmocap.engine.batch import track_batch

        res = track_batch(take, cfg)
    else:
        raise ValueError(f"unknown method {method!r}")
    track = res.tracks["body"]
    rep = {
        "method": method,
        "planes_per_frame": len(take.observations) / n,
        "frames": n,
        "frames_per_second": n / res.seconds,
        "seconds": res.seconds,
        "ratio_to_10k": n / res.seconds / 10000.0,
        "rmse_translation_mm": summarize(track, take.truth["body"])["rmse_translation_mm"],
        "covariance": covariance,
    }
    if method == "fixed-lag":
        lat = track.extra["latency_s"] * 1e3
        rep.update(
            latency_ms_p50=float(np.percentile(lat, 50)),
            latency_ms_p99=float(np.percentile(lat, 99)),
            latency_ms_mean=float(lat.mean()),
            latency_ms_max=float(lat.max()),
            lag_s=lag_s,
        )
    return rep
