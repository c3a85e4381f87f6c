"""Speed benchmarks on a simulated take held in memory (``graphmocap bench``, ``benchmarks/``).

Every method runs on the same kind of take (:func:`graphmocap.sim.ring.ring_take`: a ring of ``cameras``
linear cameras, one body of ``markers`` markers, every camera sees every marker, so about
``cameras × markers`` planes per frame) through :func:`graphmocap.tools.track.run_method`, as
``graphmocap track`` runs it. The figures are wall-clock, one process, one thread.
"""

from __future__ import annotations

import numpy as np

from graphmocap.core.metrics import summarize
from graphmocap.sim.ring import ring_take
from graphmocap.tools.track import run_method

__all__ = ["run_bench", "DEFAULT_FRAMES", "BASELINE_RATE_HZ"]

DEFAULT_FRAMES = {"baseline": 20000, "fixed-lag": 3000, "batch": 10000}
#: Frame rate of the baseline's benchmark take (its published frames/s figures were measured at 250 Hz).
BASELINE_RATE_HZ = 250.0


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
    """Time one method on a ring take of ``frames`` frames drawn with ``numpy.random.default_rng(seed)``.

    Parameters
    ----------
    method : ``baseline``, ``fixed-lag`` or ``batch``
    cameras, markers, frames : the take (``frames`` default: :data:`DEFAULT_FRAMES`)
    lag_s, covariance : smoother settings (fixed-lag window in s; marginal covariances on/off)
    seed : random seed of the take
    rate_hz : frame rate of the smoothers' take (the baseline's is :data:`BASELINE_RATE_HZ`)

    Returns
    -------
    dict with ``method``, ``planes_per_frame``, ``frames``, ``frames_per_second``, ``seconds``,
    ``ratio_to_10k`` (frames/s ÷ 10,000, the document's figure) and ``rmse_translation_mm`` (against the
    simulated truth); the baseline adds ``backend`` (``numba`` or ``numpy``), ``mean_iterations``
    (Newton iterations of the first solve) and ``solved_fraction``; the smoothers add ``covariance``,
    fixed-lag also ``latency_ms_p50``, ``latency_ms_p99``, ``latency_ms_mean``, ``latency_ms_max``
    (per-frame update time) and ``lag_s``.
    """
    n = int(frames or DEFAULT_FRAMES.get(method, 3000))
    rng = np.random.default_rng(seed)
    settings = {"smoother": {"lag_s": lag_s, "covariance": covariance}}
    if method == "baseline":
        take = ring_take(cameras, markers, n, rng, rate_hz=BASELINE_RATE_HZ)
        # load (or compile) the numba kernels on a small take first: the timing must not include them
        run_method(ring_take(cameras, markers, 50, np.random.default_rng(1)), method)
        res = run_method(take, method)
    elif method in ("fixed-lag", "batch"):
        take = ring_take(cameras, markers, n, rng, rate_hz=rate_hz)
        res = run_method(take, method, settings)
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
        "rmse_translation_mm": float(summarize(track, take.truth["body"])["rmse_translation_mm"]),
    }
    if method == "baseline":
        rep.update(
            backend=res.info["backend"],
            mean_iterations=float(np.mean(track.extra["iterations_first_solve"])),
            solved_fraction=float(np.mean(track.status == "solved")),
        )
        return rep
    rep["covariance"] = covariance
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
