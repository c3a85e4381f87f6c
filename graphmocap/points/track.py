"""Track single markers of a take (no rigid body): baseline, fixed-lag and batch."""

from __future__ import annotations

import time as _time
from collections.abc import Callable, Sequence

from graphmocap.core.model import Take
from graphmocap.points.baseline import track_marker_baseline
from graphmocap.points.config import PointsConfig
from graphmocap.points.planes import marker_planes, take_markers
from graphmocap.points.result import PointsResult
from graphmocap.points.smoother import smooth_marker

__all__ = ["POINT_METHODS", "track_points"]

POINT_METHODS = ("baseline", "fixed-lag", "batch")


def track_points(
    take: Take,
    method: str,
    cfg: PointsConfig | None = None,
    *,
    markers: Sequence[int] | None = None,
    progress: Callable[[int], None] | None = None,
) -> PointsResult:
    """Track every marker (or ``markers``) of ``take`` with ``method``.

    Parameters
    ----------
    take : Take (its bodies are not used)
    method : ``baseline``, ``fixed-lag`` or ``batch``
    cfg : settings (default :class:`PointsConfig`)
    markers : marker IDs (default: every marker with a plane)
    progress : called with the number of frames done after each marker

    Returns
    -------
    PointsResult with one :class:`~graphmocap.points.result.PointTrack` per marker, every frame present.
    """
    if method not in POINT_METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {', '.join(POINT_METHODS)}")
    cfg = cfg or PointsConfig()
    ids = take_markers(take, markers)
    planes = marker_planes(take, ids, cfg.default_plane_sigma_m)
    times = take.frame_times
    t0 = _time.perf_counter()
    tracks = {}
    per_marker: dict[str, dict] = {}
    for m in ids:
        if method == "baseline":
            tracks[m] = track_marker_baseline(planes[m], times, cfg)
        else:
            tracks[m], per_marker[str(m)] = smooth_marker(planes[m], times, cfg, method)
        if progress is not None:
            progress(take.n_frames)
    seconds = _time.perf_counter() - t0
    info: dict = {"settings": cfg.to_dict(), "markers": ids, "kind": "points"}
    if per_marker:
        info["q"] = {k: v["q"] for k, v in per_marker.items()}
        info["iterations"] = {k: v["iterations"] for k, v in per_marker.items()}
        info["converged"] = {k: v["converged"] for k, v in per_marker.items()}
        if method == "fixed-lag":
            info["lag_frames"] = next(iter(per_marker.values())).get("lag_frames")
    return PointsResult(method, tracks, seconds, info)
