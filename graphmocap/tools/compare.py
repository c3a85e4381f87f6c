"""Run several methods on one take and tabulate their accuracy and speed (``graphmocap compare``)."""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from graphmocap.core.crlb import crlb_summary, frame_bounds
from graphmocap.core.metrics import crlb_ratio_stats, summarize
from graphmocap.core.model import Take
from graphmocap.core.result import BodyTrack, TrackResult
from graphmocap.tools.track import run_method

__all__ = ["Comparison", "compare", "realtime_track", "DEFAULT_METHODS"]

DEFAULT_METHODS = ("baseline", "fixed-lag", "batch")
_KEYS = (
    "rmse_translation_mm",
    "rmse_rotation_deg",
    "p95_translation_mm",
    "max_translation_mm",
    "failed_frames",
)


@dataclass
class Comparison:
    """Outcome of :func:`compare`.

    Attributes
    ----------
    report : dict, the JSON form (see :meth:`to_json`)
    results : dict method → TrackResult (``fixed-lag-realtime`` included when fixed-lag ran)
    """

    report: dict
    results: dict[str, TrackResult] = field(default_factory=dict)

    def to_json(self) -> dict:
        """``{"take", "frames", "bodies": {NAME: {METHOD: {...}, "crlb": {...}}}}``."""
        return self.report


_WARM = False


def _warm_up() -> None:
    """Load (or, on a first install, compile) the numba kernels before anything is timed, so that the
    frames/s of the first method does not include compilation."""
    global _WARM
    if _WARM:
        return
    from graphmocap.engine.config import SmootherConfig
    from graphmocap.engine.fixed_lag import track_fixed_lag
    from graphmocap.sim.ring import ring_take

    take = ring_take(6, 4, 30, np.random.default_rng(0))
    run_method(take, "baseline")
    track_fixed_lag(take, SmootherConfig(q_rotation=0.5, q_translation=0.05, covariance=False))
    _WARM = True


def realtime_track(track: BodyTrack) -> BodyTrack:
    """The zero-latency output of a fixed-lag track as a track of its own."""
    rt = copy.copy(track)
    rt.position = track.extra["realtime_position"]
    rt.quat = track.extra["realtime_quat"]
    rt.std = track.extra.get("realtime_std")
    rt.extra = {}
    return rt


def compare(
    take: Take,
    methods: Sequence[str] = DEFAULT_METHODS,
    settings: dict | None = None,
    *,
    lag_s: float | None = None,
    name: str | None = None,
    progress: Callable[[str, int], None] | None = None,
    reference: dict[str, tuple[np.ndarray, np.ndarray]] | None = None,
) -> Comparison:
    """Run ``methods`` on ``take`` and measure each against the truth.

    Returns
    -------
    Comparison whose report holds, per body and method: ``rmse_translation_mm``,
    ``rmse_rotation_deg``, ``p95_translation_mm``, ``max_translation_mm``, ``failed_frames``,
    ``frames_per_second`` (take frames / wall-clock seconds of the whole run, all bodies), for
    fixed-lag ``latency_ms_p50``/``latency_ms_p99`` (per-frame update), ``ratio_to_baseline``
    (translation RMSE ÷ the baseline's), the per-frame efficiency ``crlb_ratio_*``, ``frames_over_5x``,
    ``frames_over_20x`` (:func:`graphmocap.core.metrics.crlb_ratio_stats`), and ``crlb`` (per-frame
    Cramér–Rao bound RMS) when the take has truth and plane sigmas (or a rig). With ``reference`` (body →
    (times, (P, 7) poses), e.g. :func:`graphmocap.io.take_io.read_reference`; never given to a tracker)
    each row also gets the :data:`graphmocap.tools.reference.REFERENCE_KEYS` agreement figures.
    """
    _warm_up()
    results: dict[str, TrackResult] = {}
    for m in methods:
        cb = (lambda n, m=m: progress(m, n)) if progress is not None else None
        results[m] = run_method(take, m, settings, lag_s=lag_s, progress=cb)
    if "fixed-lag" in results:
        fl = results["fixed-lag"]
        results["fixed-lag-realtime"] = TrackResult(
            "fixed-lag-realtime",
            {n: realtime_track(t) for n, t in fl.tracks.items()},
            seconds=fl.seconds,
            info=fl.info,
        )
    bodies: dict[str, dict] = {}
    for body in take.bodies:
        entry: dict = {}
        truth = take.truth.get(body.name)
        fc = frame_bounds(take, body.name)  # per-frame CRLB at the true poses, NaN where not bounded
        bound = None if fc is None else fc["translation_m"]
        for m, res in results.items():
            track = res.tracks[body.name]
            row: dict = {}
            if truth is not None:
                s = summarize(track, truth)
                row.update({k: s[k] for k in _KEYS})
                row["frames_evaluated"] = s["frames"]
                if bound is not None:
                    row.update(crlb_ratio_stats(track, truth, bound))
            else:
                row["failed_frames"] = int(np.sum(track.status == "failed"))
            row["weak_frames"] = int(np.sum(track.status == "weak"))  # planes present, pose poorly determined
            row["frames_per_second"] = take.n_frames / res.seconds if res.seconds > 0 else float("nan")
            # batch: Gauss–Newton iterations, the stopping rule, the stage whose solution is output and the planes
            # its outlier test rejected
            for key in ("iterations", "converged", "final_stage", "planes_rejected_by_test"):
                if body.name in (res.info.get(key) or {}):
                    row[key] = res.info[key][body.name]
            if m.startswith("fixed-lag"):
                # both outputs come from the same run, so they share its per-frame update times
                lat = results["fixed-lag"].tracks[body.name].extra["latency_s"]
                row["latency_ms_p50"] = float(np.percentile(lat, 50) * 1e3)
                row["latency_ms_p99"] = float(np.percentile(lat, 99) * 1e3)
            if reference and body.name in reference:
                from graphmocap.tools.reference import reference_agreement

                row.update(reference_agreement(track, *reference[body.name]))
            entry[m] = row
        if truth is not None and "baseline" in entry:
            base = entry["baseline"].get("rmse_translation_mm")
            for row in entry.values():
                r = row.get("rmse_translation_mm")
                row["ratio_to_baseline"] = float(r / base) if base and np.isfinite(base) and r is not None else None
        if bound is not None and np.isfinite(bound).any():
            c = crlb_summary(fc)
            entry["crlb"] = {
                "rmse_translation_mm": c["translation_mm"],
                "rmse_rotation_deg": c["rotation_deg"],
                "frames": c["frames"],
            }
        bodies[body.name] = entry
    report = {
        "take": name or take.meta.get("path") or take.meta.get("scenario"),
        "frames": take.n_frames,
        "bodies": bodies,
    }
    return Comparison(report, results)
