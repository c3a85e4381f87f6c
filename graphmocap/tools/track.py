"""Run a tracking method on a take (the library call behind ``graphmocap track``)."""

from __future__ import annotations

from collections.abc import Callable, Sequence

from graphmocap.core.model import Take
from graphmocap.core.result import TrackResult
from graphmocap.points.result import PointsResult

__all__ = ["METHODS", "run_method", "convergence_warnings"]

#: Method names accepted by :func:`run_method` (``fixed-lag-realtime`` is an output of ``fixed-lag``).
METHODS = ("baseline", "fixed-lag", "batch")


def run_method(
    take: Take,
    method: str,
    settings: dict | None = None,
    *,
    direction: str = "forward",
    lag_s: float | None = None,
    progress: Callable[[int], None] | None = None,
    points: bool = False,
    markers: Sequence[int] | None = None,
) -> TrackResult | PointsResult:
    """Track every body of ``take`` with ``method`` (with ``points``: every single marker, no body needed).

    Parameters
    ----------
    take : Take
    method : ``baseline``, ``fixed-lag`` or ``batch``
    settings : dict, optional
        Solver settings with optional sections ``baseline`` and ``smoother`` (the layout of
        ``configs/solvers/*.yaml``), and ``lighthouse`` (``calibration``: ``full`` (default), ``base``,
        ``ideal`` or ``off``; ``max_passes``; ``tol_rad``) for takes of Lighthouse angles, which are tracked
        inside :func:`graphmocap.tools.lighthouse_cal.track_calibrated`, and ``status`` (``weak_std_m``, m, or
        null: a ``solved`` frame whose own planes bound its position worse than this becomes ``weak``,
        :mod:`graphmocap.core.weak`).
    direction : baseline only: ``forward``, ``backward`` or ``both``
    lag_s : fixed-lag window (s), overrides the settings
    progress : callable taking a number of frames done, for progress bars
    points : track single markers instead of bodies (:func:`graphmocap.tools.points.run_points`); returns a
        :class:`~graphmocap.points.result.PointsResult`
    markers : with ``points``: the marker IDs (default: every marker with a plane)
    """
    if points:
        from graphmocap.tools.points import run_points

        return run_points(take, method, settings, markers=markers, lag_s=lag_s, progress=progress)
    settings = settings or {}
    lh = dict(settings.get("lighthouse") or {})
    if lh.get("calibration", "full") != "off":
        from graphmocap.tools.lighthouse_cal import has_lighthouse, needs_correction, track_calibrated

        if has_lighthouse(take):  # Lighthouse angles: the factory calibration loop around the method
            mode = str(lh.get("calibration", "full"))
            if mode == "full" and not needs_correction(take):
                mode = "base"
            inner = dict(settings, lighthouse={"calibration": "off"})
            return track_calibrated(
                take,
                lambda t: run_method(t, method, inner, direction=direction, lag_s=lag_s, progress=progress),
                mode=mode,
                max_passes=int(lh.get("max_passes", 4)),
                tol_rad=float(lh.get("tol_rad", 1e-6)),
            )
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    res = _run_plain(take, method, settings, direction, lag_s, progress)
    weak_std_m = weak_threshold(settings)
    if weak_std_m is not None:  # solved frames whose own planes fix the pose only poorly (core/weak.py)
        from graphmocap.core.weak import mark_weak_result

        mark_weak_result(take, res, weak_std_m)
    return res


def weak_threshold(settings: dict | None) -> float | None:
    """The ``status.weak_std_m`` solver setting (m; default :data:`graphmocap.core.weak.DEFAULT_WEAK_STD_M`),
    None when set to null (no frame is marked ``weak``)."""
    from graphmocap.core.weak import DEFAULT_WEAK_STD_M

    st = dict((settings or {}).get("status") or {})
    unknown = sorted(set(st) - {"weak_std_m"})
    if unknown:
        raise ValueError(f"unknown status setting(s): {', '.join(unknown)}")
    v = st.get("weak_std_m", DEFAULT_WEAK_STD_M)
    if v is None:
        return None
    try:
        v = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"status setting weak_std_m must be a length (m) or null, got {v!r}") from None
    if not (v > 0):
        raise ValueError(f"status setting weak_std_m must be positive, got {v}")
    return v


def _run_plain(take: Take, method: str, settings: dict, direction: str, lag_s, progress) -> TrackResult:
    if method == "baseline":
        from graphmocap.baseline import BaselineConfig, track_baseline

        cfg = BaselineConfig.from_dict(settings.get("baseline"))
        return track_baseline(take, cfg, direction=direction)
    if method in ("fixed-lag", "batch"):
        from graphmocap.engine.config import SmootherConfig

        sm = dict(settings.get("smoother") or {})
        if lag_s is not None:
            sm["lag_s"] = float(lag_s)
        cfg = SmootherConfig.from_dict(sm)
        if method == "fixed-lag":
            from graphmocap.engine.fixed_lag import track_fixed_lag

            return track_fixed_lag(take, cfg, progress=progress)
        from graphmocap.engine.batch import track_batch

        return track_batch(take, cfg, progress=progress)
    raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")


def convergence_warnings(result: TrackResult) -> list[str]:
    """One line per body whose batch optimisation stopped at the iteration cap instead of converging."""
    its = result.info.get("iterations") or {}
    return [
        f"warning: {result.method} did not converge for body {name!r} ({its.get(name, '?')} iterations, the "
        "max_iterations cap); raise smoother.max_iterations or check the take"
        for name, ok in (result.info.get("converged") or {}).items()
        if not ok
    ]
