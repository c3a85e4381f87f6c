"""Marker truth of a simulated take (pure): ``p = R X + t`` from the body truth and the body geometry.

The simulator makes every plane from the marker's world position ``R X + t`` at the true pose
(:mod:`graphmocap.sim.simulate`), so the body truth (``truth/<body>.tum``) and ``bodies.yaml`` give the
markers' true positions exactly — no separate marker-truth file is needed, and every existing simulated take
has it. (For the ``real_*`` scenarios the poses are the rigid fits of the recorded clusters, so this is the
truth of the simulated observations; the recorded marker samples differ from it by the recording's jitter.)
"""

from __future__ import annotations

import numpy as np

from graphmocap.core.geometry import quat_to_rotmat
from graphmocap.core.model import Take

__all__ = ["marker_truth"]


def marker_truth(take: Take) -> dict[int, np.ndarray]:
    """Marker ID → (F, 3) true world position (m) at the frame times, NaN where the body has no truth."""
    out: dict[int, np.ndarray] = {}
    for b in take.bodies:
        tr = take.truth.get(b.name)
        if tr is None:
            continue
        ok = np.all(np.isfinite(tr), axis=1)
        R = np.full((take.n_frames, 3, 3), np.nan)
        R[ok] = quat_to_rotmat(tr[ok, 3:])
        for i, m in enumerate(b.marker_ids):
            out[int(m)] = np.einsum("fab,b->fa", R, b.points[i]) + tr[:, :3]  # p = R X + t
    return out
