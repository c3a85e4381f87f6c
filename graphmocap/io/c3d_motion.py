"""Real recorded motion from C3D files: the marker trajectories, and the rigid clusters fitted to them.

A C3D file holds 3D marker trajectories; :func:`load_cluster` reads one and fits a rigid cluster of
them (e.g. ``Knee_Marker1-4``) with :func:`graphmocap.sim.recorded.fit_recorded_cluster` (the Kabsch
fit and everything else that needs no file lives in :mod:`graphmocap.sim.recorded`).

Missing samples are NaN; some writers store exact zeros instead, which are treated as missing too.
Units follow the ``POINT:UNITS`` parameter (``mm``, ``cm`` or ``m``) and are converted to metres.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import ezc3d
import numpy as np

from graphmocap.sim.recorded import ClusterFit, fit_recorded_cluster

__all__ = [
    "REAL_MOTION_ENV",
    "real_motion_dir",
    "resolve_real_motion_file",
    "C3DPoints",
    "read_c3d_points",
    "load_cluster",
]

#: Environment variable overriding the folder holding the real-motion C3D files.
REAL_MOTION_ENV = "GRAPHMOCAP_REAL_MOTION_DIR"

_UNIT_SCALE = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}


def real_motion_dir() -> Path:
    """Folder of the real-motion C3D files: ``$GRAPHMOCAP_REAL_MOTION_DIR``, else ``../shared/data/real-motion``
    next to the repository."""
    env = os.environ.get(REAL_MOTION_ENV)
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2].parent / "shared" / "data" / "real-motion"


def resolve_real_motion_file(name: str | Path) -> Path:
    """An existing absolute path as given, else ``real_motion_dir() / name``.

    Raises
    ------
    FileNotFoundError naming the places looked at (and the environment variable to set).
    """
    p = Path(name)
    if p.is_absolute() and p.exists():
        return p
    q = real_motion_dir() / p
    if q.exists():
        return q
    raise FileNotFoundError(
        f"real-motion file {str(name)!r} not found: looked at {q} (folder from "
        f"${REAL_MOTION_ENV} or the default ../shared/data/real-motion next to the repository)"
    )


@dataclass(frozen=True)
class C3DPoints:
    """Marker trajectories of a C3D file.

    Attributes
    ----------
    path : source file
    labels : point labels, in file order
    rate_hz : point rate (Hz)
    points : (F, N, 3) positions in metres, NaN where missing
    """

    path: Path
    labels: list[str]
    rate_hz: float
    points: np.ndarray


def read_c3d_points(path: str | Path) -> C3DPoints:
    """Read the 3D points of a C3D file (metres, NaN where missing; exact ``(0, 0, 0)`` counts as missing)."""
    path = Path(path)
    c = ezc3d.c3d(str(path))
    par = c["parameters"]["POINT"]
    units = str(par["UNITS"]["value"][0]).strip().lower() if "UNITS" in par else "mm"
    if units not in _UNIT_SCALE:
        raise ValueError(f"{path}: unsupported POINT:UNITS {units!r} (expected one of {sorted(_UNIT_SCALE)})")
    labels = [str(s).strip() for s in par["LABELS"]["value"]]
    k = 2
    while f"LABELS{k}" in par:  # files with more than 255 points continue the labels in LABELS2, ...
        labels += [str(s).strip() for s in par[f"LABELS{k}"]["value"]]
        k += 1
    raw = np.asarray(c["data"]["points"][:3], float)  # (3, N, F)
    pts = np.transpose(raw, (2, 1, 0)) * _UNIT_SCALE[units]  # (F, N, 3), metres
    zero = np.all(raw.transpose(2, 1, 0) == 0.0, axis=2)  # writers that store gaps as zeros
    pts[zero] = np.nan
    pts[~np.all(np.isfinite(pts), axis=2)] = np.nan
    return C3DPoints(path, labels[: pts.shape[1]], float(par["RATE"]["value"][0]), pts)


def load_cluster(
    path: str | Path,
    patterns: str | Sequence[str],
    *,
    frames: Sequence[int] | None = None,
    label_swaps: Sequence[dict] = (),
    min_markers: int = 3,
    n_iter: int = 2,
    data: C3DPoints | None = None,
) -> ClusterFit:
    """Read a C3D file, select a cluster by labels and fit it (see :func:`~graphmocap.sim.recorded.fit_cluster`).

    Parameters
    ----------
    path : C3D file
    patterns : label names or globs (``'Knee_Marker*'``, ``'boite:*'``)
    frames : optional ``[start, stop)`` window (file frame indices)
    label_swaps : ``[{frame, a, b}]`` recorded swaps (file frame indices) undone before the fit
    min_markers, n_iter : see :func:`~graphmocap.sim.recorded.fit_cluster`
    data : an already-read file (skips reading ``path`` again)
    """
    d = read_c3d_points(path) if data is None else data
    return fit_recorded_cluster(
        d.labels,
        d.points,
        d.rate_hz,
        patterns,
        frames=frames,
        label_swaps=label_swaps,
        min_markers=min_markers,
        n_iter=n_iter,
        source=str(d.path),
    )
