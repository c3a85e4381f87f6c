"""Accuracy of a track against the take's truth (``graphmocap evaluate``)."""

from __future__ import annotations

import numpy as np

from graphmocap.core.metrics import summarize
from graphmocap.core.result import BodyTrack, TrackResult

__all__ = ["evaluate_result", "evaluate_track"]


def evaluate_track(track: BodyTrack, truth: np.ndarray) -> dict:
    """Error statistics of one body's track (see :func:`graphmocap.core.metrics.summarize`)."""
    return summarize(track, truth)


def evaluate_result(result: TrackResult, truth: dict[str, np.ndarray]) -> dict:
    """Per-body error statistics of ``result`` against ``truth`` (body name → (F, 7)).

    Returns
    -------
    ``{"method": str, "bodies": {name: summary}}``; bodies without truth are skipped.
    """
    bodies = {}
    for name, track in result.tracks.items():
        if name in truth:
            bodies[name] = evaluate_track(track, truth[name])
    return {"method": result.method, "bodies": bodies}
