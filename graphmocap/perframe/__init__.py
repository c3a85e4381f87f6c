"""The per-frame solve both the baseline and the smoothers build on (pure: numpy, optional numba).

One frame's planes ``n_i·p = d_i`` through body points ``X_i`` → the least-squares pose, by the
document's Newton method on its rotation parameterisation (:mod:`graphmocap.perframe.solver`, with the
compiled twin :mod:`graphmocap.perframe.kernels`), and the 24 cube rotations that start it without a
prediction.
"""

from graphmocap.perframe.solver import (
    BatchSolution,
    FrameSolution,
    cube_rotations,
    p_from_rotation,
    rotation_from_p,
    rotation_from_p_derivatives,
    solve_frame,
    solve_frames,
)

__all__ = [
    "BatchSolution",
    "FrameSolution",
    "cube_rotations",
    "p_from_rotation",
    "rotation_from_p",
    "rotation_from_p_derivatives",
    "solve_frame",
    "solve_frames",
]
