"""GTSAM factors for point-on-plane measurements from linear (1-D) cameras (pure: gtsam + numpy).

* :func:`PointOnPlaneFactor` — one plane, scalar residual, any GTSAM noise model (reference).
* :func:`StackedPlaneFactor` — every plane of one body in one frame, per-plane sigmas and robust kernels
  computed inside one ``CustomFactor`` (equal to the per-plane factors with ``noiseModel.Robust``).
* :func:`MultiPoseStackedPlaneFactor` — the same over several pose keys (strobe-time interpolation).
* :func:`plane_residuals`, :func:`plane_weights` — diagnostics at a pose.
* :mod:`graphmocap.factors.kernels` — the M-estimators, equal to GTSAM's ``noiseModel.mEstimator``.
* :mod:`graphmocap.factors.interp` — WNOA-interpolated plane factors (``gtsam.WnoaInterpFactorPose3``).
"""

from graphmocap.factors.kernels import DEFAULT_KERNEL_PARAMS, KERNELS, robust_noise_model
from graphmocap.factors.point_on_plane import PointOnPlaneFactor
from graphmocap.factors.stacked import (
    MultiPoseStackedPlaneFactor,
    StackedPlaneFactor,
    plane_residuals,
    plane_weights,
    plane_whitened_residuals,
)

__all__ = [
    "KERNELS",
    "DEFAULT_KERNEL_PARAMS",
    "robust_noise_model",
    "PointOnPlaneFactor",
    "StackedPlaneFactor",
    "MultiPoseStackedPlaneFactor",
    "plane_residuals",
    "plane_weights",
    "plane_whitened_residuals",
]
