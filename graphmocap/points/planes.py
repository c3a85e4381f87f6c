"""The planes of each marker of a take (pure)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from graphmocap.core.model import Take

__all__ = ["MarkerPlanes", "marker_planes", "take_markers"]


@dataclass(frozen=True)
class MarkerPlanes:
    """The planes reported with one marker's ID, in take order (by frame, then time).

    Attributes
    ----------
    marker : int
    rows : (N,) row indices into ``take.observations``
    frame : (N,) int frame index; time : (N,) measurement time (s)
    normal : (N, 3) unit normals; offset : (N,) ``d`` (m)
    sigma : (N,) plane sigma (m), the take's value or ``default_plane_sigma_m`` where it gives none (NaN, 0)
    camera : (N,) camera IDs
    """

    marker: int
    rows: np.ndarray
    frame: np.ndarray
    time: np.ndarray
    normal: np.ndarray
    offset: np.ndarray
    sigma: np.ndarray
    camera: np.ndarray

    def __len__(self) -> int:
        return int(self.rows.shape[0])


def take_markers(take: Take, markers: Sequence[int] | None = None) -> list[int]:
    """The marker IDs to track: ``markers`` (checked) or every marker with a plane, ascending.

    Raises
    ------
    ValueError
        A requested marker has no plane in the take.
    """
    seen = np.unique(take.observations.marker)
    if markers is None:
        return [int(m) for m in seen]
    out = sorted({int(m) for m in markers})
    missing = [m for m in out if m not in set(seen.tolist())]
    if missing:
        raise ValueError(f"marker(s) {', '.join(map(str, missing))} have no plane in the take")
    return out


def marker_planes(take: Take, markers: Sequence[int], default_sigma_m: float) -> dict[int, MarkerPlanes]:
    """:class:`MarkerPlanes` of each marker in ``markers``."""
    obs = take.observations
    order = np.argsort(obs.marker, kind="stable")  # rows grouped by marker, take order inside
    sorted_ids = obs.marker[order]
    out = {}
    for m in markers:
        lo, hi = np.searchsorted(sorted_ids, [m, m + 1])
        rows = order[lo:hi]
        sig = obs.sigma[rows].copy()
        sig[~(np.isfinite(sig) & (sig > 0))] = default_sigma_m
        out[int(m)] = MarkerPlanes(
            int(m), rows, obs.frame[rows], obs.time[rows], obs.normal[rows], obs.offset[rows], sig, obs.camera[rows]
        )
    return out
