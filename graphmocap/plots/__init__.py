"""Figures (matplotlib, Agg canvas, PNG): method comparison on a take and the camera-count sweep.

This layer may import matplotlib; the pure core never does. Figures are drawn on
:class:`matplotlib.figure.Figure` objects with an Agg canvas, so no pyplot state or GUI backend is touched.
"""

from graphmocap.plots._data import MIN_PLANES, camera_residuals, planes_per_frame, wrong_id_frames
from graphmocap.plots.comparison import plot_comparison
from graphmocap.plots.sweep import plot_sweep

__all__ = ["MIN_PLANES", "camera_residuals", "planes_per_frame", "plot_comparison", "plot_sweep", "wrong_id_frames"]
