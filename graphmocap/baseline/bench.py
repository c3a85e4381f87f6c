"""Speed benchmark of the baseline (called by ``graphmocap bench`` and benchmarks/bench_baseline.py).

The take is simulated in memory (:func:`graphmocap.sim.ring.ring_take`): a ring of linear cameras around a
rigid body of ``markers`` markers that translates and spins (several full turns); every camera sees every
marker (``cameras × markers`` planes per frame), 0.1 px reading noise.
"""

from __future__ import annotations

import numpy as np

from graphmocap.baseline.tracker import BaselineConfig, numba_available, track_baseline
from graphmocap.core.metrics import summarize
from graphmocap.sim.ring import ring_take

__all__ = ["bench_baseline"]


def bench_baseline(
    cameras: int = 12,
    markers: int = 6,
    frames: int = 20000,
    rng: np.random.Generator | None = None,
    config: BaselineConfig | None = None,
) -> dict:
    """Time :func:`track_baseline` (forward, default settings incl. the noise filter) on a simulated take.

    Returns
    -------
    dict with ``method`` (backend: ``numba`` or ``numpy``), ``planes_per_frame``, ``frames``,
    ``frames_per_second``, ``seconds``, ``ratio_to_10k`` (frames/s ÷ 10,000, the document's figure),
    ``mean_iterations`` (Newton iterations of the first solve), ``solved_fraction`` and
    ``rmse_translation_mm`` (against the simulated truth).
    """
    cfg = config or BaselineConfig()
    take = ring_take(cameras, markers, frames, rng)
    if numba_available() and cfg.backend != "numpy":
        track_baseline(ring_take(cameras, markers, 50, np.random.default_rng(1)), cfg)  # load / compile kernels
    res = track_baseline(take, cfg)
    tr = res.tracks["body"]
    fps = frames / res.seconds
    return {
        "method": res.info["backend"],
        "planes_per_frame": len(take.observations) / frames,
        "frames": frames,
        "frames_per_second": fps,
        "seconds": res.seconds,
        "ratio_to_10k": fps / 10000.0,
        "mean_iterations": float(np.mean(tr.extra["iterations_first_solve"])),
        "solved_fraction": float(np.mean(tr.status == "solved")),
        "rmse_translation_mm": float(summarize(tr, take.truth["body"])["rmse_translation_mm"]),
    }
