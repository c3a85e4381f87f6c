"""Accuracy of a track against the take's truth (``graphmocap evaluate``)."""

from __future__ import annotations

import numpy as np

from graphmocap.core.crlb import frame_bounds
from graphmocap.core.metrics import crlb_ratio_stats, summarize
from graphmocap.core.model import Take
from graphmocap.core.result import BodyTrack, TrackResult
from graphmocap.points.result import PointsResult

__all__ = ["evaluate_result", "evaluate_track"]


def evaluate_track(track: BodyTrack, truth: np.ndarray, bound_m: np.ndarray | None = None) -> dict:
    """Error statistics of one body's track (see :func:`graphmocap.core.metrics.summarize`), plus the
    per-frame efficiency against the CRLB (:func:`graphmocap.core.metrics.crlb_ratio_stats`) when ``bound_m``
    (the (F,) per-frame translation bound, m) is given."""
    out = summarize(track, truth)
    out["weak_frames"] = int(np.sum(track.status == "weak"))  # planes present, pose poorly determined
    if bound_m is not None:
        out.update(crlb_ratio_stats(track, truth, bound_m))
    return out


def evaluate_result(
    result: TrackResult | PointsResult,
    truth: dict[str, np.ndarray],
    take: Take | None = None,
    reference: dict[str, tuple[np.ndarray, np.ndarray]] | None = None,
) -> dict:
    """Per-body error statistics of ``result`` against ``truth`` (body name → (F, 7)).

    With ``take`` (the take the result was tracked on) each body also gets the CRLB-ratio statistics.

    Returns
    -------
    ``{"method": str, "bodies": {name: summary}}``; bodies without truth are skipped. A
    :class:`~graphmocap.points.result.PointsResult` (``track --points``) is evaluated against the marker truth
    instead (:func:`graphmocap.tools.points.evaluate_points`, needs ``take``). With ``reference``
    (body → (times, poses), the recording's own poses) also ``"reference": {name: figures}``
    (:func:`graphmocap.tools.reference.result_agreement`).
    """
    if isinstance(result, PointsResult):
        if take is None:
            raise ValueError("evaluating a points result needs the take (its body truth gives the marker truth)")
        from graphmocap.tools.points import evaluate_points

        return evaluate_points(result, take)
    bodies = {}
    for name, track in result.tracks.items():
        if name in truth:
            fc = frame_bounds(take, name) if take is not None else None
            bodies[name] = evaluate_track(track, truth[name], None if fc is None else fc["translation_m"])
    out = {"method": result.method, "bodies": bodies}
    if reference:
        from graphmocap.tools.reference import result_agreement

        out["reference"] = result_agreement(result, reference)
        for name, row in out["reference"].items():
            if name in result.tracks:
                row["weak_frames"] = int(np.sum(result.tracks[name].status == "weak"))
    return out
