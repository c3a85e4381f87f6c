"""The fixed-lag smoother (pure: gtsam + numpy + numba).

* :mod:`~graphmocap.engine.fixed_lag.tracker` — :class:`FixedLagTracker`, one body frame by frame;
* :mod:`~graphmocap.engine.fixed_lag.window` — :class:`ChainWindow`, the default window: ``gtsam.ISAM2`` driven
  as a time-ordered chain (the tracker's ``smoother: chain``);
* :mod:`~graphmocap.engine.fixed_lag.information` — :class:`InformationChain`, the window's linear system in
  information form beside ISAM2 (the lagged covariance);
* :mod:`~graphmocap.engine.fixed_lag.recorder` — :class:`FixedLagRecorder` and :func:`track_fixed_lag`, a whole
  take (``graphmocap track`` and ``live``).

Imports go down this list's reverse (recorder → tracker → window → information → the shared ``engine``
modules), never back.
"""

from graphmocap.engine.fixed_lag.information import InformationChain
from graphmocap.engine.fixed_lag.window import ChainWindow

from graphmocap.engine.fixed_lag.tracker import FixedLagEstimate, FixedLagTracker  # isort: skip
from graphmocap.engine.fixed_lag.recorder import FixedLagRecorder, fixed_lag_info, track_fixed_lag  # isort: skip

__all__ = [
    "ChainWindow",
    "FixedLagEstimate",
    "FixedLagRecorder",
    "FixedLagTracker",
    "InformationChain",
    "fixed_lag_info",
    "track_fixed_lag",
]
