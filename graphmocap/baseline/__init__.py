"""The document's baseline method: per-frame least squares over planes, Newton on F(P) = 0.

Public API: :func:`track_baseline` / :class:`BaselineConfig` (whole takes), :func:`solve_frame` /
:func:`solve_frames` (one or many frames, reusable for initialisation), :class:`MarkerKalmanBank`.
"""

from graphmocap.baseline.kalman import MarkerKalmanBank, kalman_model, make_filterpy_filter
from graphmocap.baseline.solver import (
    BatchSolution,
    FrameSolution,
    p_from_rotation,
    rotation_from_p,
    rotation_from_p_derivatives,
    solve_frame,
    solve_frames,
)
from graphmocap.baseline.tracker import BaselineConfig, numba_available, track_baseline

__all__ = [
    "BaselineConfig",
    "BatchSolution",
    "FrameSolution",
    "MarkerKalmanBank",
    "kalman_model",
    "make_filterpy_filter",
    "numba_available",
    "p_from_rotation",
    "rotation_from_p",
    "rotation_from_p_derivatives",
    "solve_frame",
    "solve_frames",
    "track_baseline",
]
