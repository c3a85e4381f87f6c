"""The document's baseline method: per-frame least squares over planes, Newton on F(P) = 0.

Public API: :func:`track_baseline` / :class:`BaselineConfig` (whole takes), :class:`MarkerKalmanBank`.
The per-frame solve itself (:func:`~graphmocap.perframe.solve_frame`, shared with the smoothers' start)
lives in :mod:`graphmocap.perframe`.
"""

from graphmocap.baseline.kalman import MarkerKalmanBank, kalman_model, make_filterpy_filter
from graphmocap.baseline.tracker import BaselineConfig, numba_available, track_baseline

__all__ = [
    "BaselineConfig",
    "MarkerKalmanBank",
    "kalman_model",
    "make_filterpy_filter",
    "numba_available",
    "track_baseline",
]
