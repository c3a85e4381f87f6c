"""Recorded motion (pure): rigid marker clusters of a recording → true poses, real gaps, placement.

A rigid cluster of recorded markers (e.g. ``Knee_Marker1-4`` of a C3D file, read by
:mod:`graphmocap.io.c3d_motion`) gives a true rigid-body motion: the body geometry is estimated from
the recording and a pose is fitted per frame with Kabsch. The recording's gaps are kept as per-marker
visibility, so a marker missing in the recording is not observed in a simulated take either.
Placing the fitted clusters in front of a rig is :func:`graphmocap.sim.scenario.recorded_motion`.
"""

from __future__ import annotations

import fnmatch
import re
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from graphmocap.core.geometry import kabsch, rotmat_to_quat
from graphmocap.sim.motion import SampledMotion

__all__ = [
    "select_labels",
    "apply_label_swaps",
    "ClusterFit",
    "fit_cluster",
    "fit_recorded_cluster",
    "placement_transform",
]


def _natural_key(s: str) -> list:
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", s)]


def select_labels(labels: Sequence[str], patterns: str | Sequence[str]) -> list[int]:
    """Indices of the labels matching ``patterns`` (exact names or globs such as ``'boite:*'``).

    Each pattern's matches are taken in natural order (``Marker2`` before ``Marker10``); patterns are
    taken in the given order; duplicates are dropped. Raises ``KeyError`` if a pattern matches nothing.
    """
    pats = [patterns] if isinstance(patterns, str) else list(patterns)
    out: list[int] = []
    for pat in pats:
        hits = [i for i, lab in enumerate(labels) if fnmatch.fnmatchcase(lab, pat)]
        if not hits:
            raise KeyError(f"no C3D label matches {pat!r} (labels: {', '.join(labels)})")
        for i in sorted(hits, key=lambda i: _natural_key(labels[i])):
            if i not in out:
                out.append(i)
    return out


def apply_label_swaps(points: np.ndarray, labels: Sequence[str], swaps: Sequence[dict]) -> np.ndarray:
    """Undo recorded label swaps: in frame ``s['frame']`` exchange the columns labelled ``s['a']`` and ``s['b']``.

    Parameters
    ----------
    points : (F, M, 3) cluster trajectories, columns in ``labels`` order
    labels : (M,) labels of the columns
    swaps : list of ``{frame, a, b}`` (frame index into ``points``)

    Returns
    -------
    (F, M, 3) copy with the swapped samples put back under their true labels.
    """
    out = np.array(points, float, copy=True)
    for s in swaps:
        f, a, b = int(s["frame"]), list(labels).index(s["a"]), list(labels).index(s["b"])
        out[f, [a, b]] = out[f, [b, a]]
    return out


@dataclass(frozen=True, eq=False)
class ClusterFit:
    """Rigid fit of a marker cluster over a recording.

    Attributes
    ----------
    labels : (M,) marker labels
    body_points : (M, 3) marker positions in the body frame (m); origin at their centroid, axes
        those of the world at the first fully visible frame (before refinement)
    rotations : (F, 3, 3) body → world rotations; interpolated (slerp) where not fitted
    translations : (F, 3) body origin in the world (m); interpolated (linear) where not fitted
    fitted : (F,) bool, frames with >= ``min_markers`` visible markers (pose fitted there)
    visible : (F, M) bool, markers present in the recording
    residual_rms_m : (F,) RMS distance between fitted and recorded markers (m), NaN where not fitted
    rate_hz : frame rate (Hz)
    points : (F, M, 3) the recorded trajectories the fit used (m, NaN where missing; swaps undone)
    """

    labels: list[str]
    body_points: np.ndarray
    rotations: np.ndarray
    translations: np.ndarray
    fitted: np.ndarray
    visible: np.ndarray
    residual_rms_m: np.ndarray
    rate_hz: float
    points: np.ndarray = field(repr=False)

    @property
    def n_frames(self) -> int:
        return int(self.fitted.shape[0])

    @property
    def rms_m(self) -> float:
        """Cluster rigidity: RMS fit residual (m) over every recorded marker sample of the fitted frames."""
        r = self.residuals()
        return float(np.sqrt(np.nanmean(r[self.fitted] ** 2)))

    @property
    def quats(self) -> np.ndarray:
        """(F, 4) ``[qx, qy, qz, qw]`` of :attr:`rotations`."""
        return rotmat_to_quat(self.rotations)

    def predicted(self) -> np.ndarray:
        """(F, M, 3) marker positions implied by the fitted poses (m)."""
        return np.einsum("fab,mb->fma", self.rotations, self.body_points) + self.translations[:, None]

    def residuals(self, points: np.ndarray | None = None) -> np.ndarray:
        """(F, M) distance (m) between :meth:`predicted` and recorded ``points`` (NaN where not recorded)."""
        if points is None:
            points = self.points
        return np.linalg.norm(self.predicted() - points, axis=2)

    def motion(self) -> SampledMotion:
        """The fitted (and gap-interpolated) poses as a :class:`SampledMotion` on the frame times."""
        return SampledMotion(np.arange(self.n_frames) / self.rate_hz, self.translations, self.quats)


def _fit_frames(points: np.ndarray, visible: np.ndarray, body: np.ndarray, ok: np.ndarray):
    """Kabsch pose of every frame in ``ok`` from its visible markers."""
    n = len(points)
    R = np.tile(np.eye(3), (n, 1, 1))
    t = np.zeros((n, 3))
    for f in np.flatnonzero(ok):
        v = visible[f]
        R[f], t[f] = kabsch(body[v], points[f, v])
    return R, t


def fit_cluster(
    points: np.ndarray,
    *,
    labels: Sequence[str] | None = None,
    rate_hz: float = 1.0,
    min_markers: int = 3,
    n_iter: int = 2,
) -> ClusterFit:
    """Estimate a cluster's rigid geometry and fit a pose per frame.

    Geometry: start from the first frame with the most visible markers (coordinates relative to its
    centroid); then ``n_iter`` times: fit every frame with Kabsch, express each recorded marker in
    the body frame ``X = Rᵀ(p − t)``, take the per-marker median over frames and re-centre. Frames
    with fewer than ``min_markers`` markers get poses interpolated from their fitted neighbours
    (linear translation, slerp rotation; held constant before the first / after the last fit).

    Parameters
    ----------
    points : (F, M, 3) trajectories (m), NaN where missing
    labels : (M,) marker labels (default ``m0, m1, ...``)
    rate_hz : frame rate (Hz)
    min_markers : markers needed for a pose (>= 3)
    n_iter : geometry refinement passes
    """
    P = np.asarray(points, float)
    n_frames, n_markers, _ = P.shape
    if n_markers < 3 or min_markers < 3:
        raise ValueError("fit_cluster: a rigid pose needs a cluster of >= 3 markers and min_markers >= 3")
    labels = [f"m{i}" for i in range(n_markers)] if labels is None else list(labels)
    visible = np.all(np.isfinite(P), axis=2)
    count = visible.sum(axis=1)
    ok = count >= min_markers
    if not np.any(ok):
        raise ValueError(f"fit_cluster: no frame has >= {min_markers} of the markers {labels}")
    best = count.max()
    if best < n_markers:
        raise ValueError(f"fit_cluster: no frame shows all markers {labels}; cannot define the body geometry")
    f0 = int(np.flatnonzero(count == best)[0])
    body = P[f0] - P[f0].mean(axis=0)
    for _ in range(n_iter):
        R, t = _fit_frames(P, visible, body, ok)
        X = np.einsum("fba,fmb->fma", R, P - t[:, None])  # X = Rᵀ (p − t)
        X[~ok] = np.nan
        body = np.nanmedian(X, axis=0)
        body = body - body.mean(axis=0)  # origin at the centroid
    R, t = _fit_frames(P, visible, body, ok)
    # interpolate the frames without a fit
    times = np.arange(n_frames) / rate_hz
    q = rotmat_to_quat(R)
    interp = SampledMotion(times[ok], t[ok], q[ok], interpolation="linear")  # (gap fill: as before)
    t_all, R_all = interp.poses(times)
    t_all[ok], R_all[ok] = t[ok], R[ok]
    pred = np.einsum("fab,mb->fma", R_all, body) + t_all[:, None]
    d2 = np.where(visible, np.sum((pred - P) ** 2, axis=2), 0.0)
    res = np.full(n_frames, np.nan)
    res[ok] = np.sqrt(d2[ok].sum(axis=1) / count[ok])  # RMS over the frame's recorded markers
    return ClusterFit(labels, body, R_all, t_all, ok, visible, res, float(rate_hz), P)


def fit_recorded_cluster(
    labels: Sequence[str],
    points: np.ndarray,
    rate_hz: float,
    patterns: str | Sequence[str],
    *,
    frames: Sequence[int] | None = None,
    label_swaps: Sequence[dict] = (),
    min_markers: int = 3,
    n_iter: int = 2,
    source: str = "recording",
) -> ClusterFit:
    """Select a cluster of a recording by labels and fit it (see :func:`fit_cluster`).

    Parameters
    ----------
    labels : (N,) labels of the recorded points
    points : (F, N, 3) recorded trajectories (m), NaN where missing
    rate_hz : frame rate (Hz)
    patterns : label names or globs (``'Knee_Marker*'``, ``'boite:*'``)
    frames : optional ``[start, stop)`` window (recording frame indices)
    label_swaps : ``[{frame, a, b}]`` recorded swaps (recording frame indices) undone before the fit
    min_markers, n_iter : see :func:`fit_cluster`
    source : how errors name the recording (its file)
    """
    cols = select_labels(labels, patterns)
    sel = [labels[i] for i in cols]
    P = points[:, cols]
    start, stop = (0, P.shape[0]) if frames is None else (int(frames[0]), int(frames[1]))
    if not 0 <= start < stop <= points.shape[0]:
        raise ValueError(f"{source}: frame window {[start, stop]} outside [0, {points.shape[0]}]")
    swaps = [
        {**s, "frame": int(s["frame"]) - start}
        for s in label_swaps
        if s["a"] in sel and s["b"] in sel and start <= int(s["frame"]) < stop
    ]
    P = apply_label_swaps(P[start:stop], sel, swaps)
    return fit_cluster(P, labels=sel, rate_hz=rate_hz, min_markers=min_markers, n_iter=n_iter)


def placement_transform(
    translations: Sequence[np.ndarray],
    center: Sequence[float] | np.ndarray,
    *,
    up_axis: str = "z",
    yaw_deg: float = 0.0,
    weights: Sequence[np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Rigid map ``x' = A x + s`` placing recorded motion in front of a rig.

    ``A`` turns the recording's ``up_axis`` (``x``, ``y``, ``z``) onto world +z, then yaws by
    ``yaw_deg`` about +z; ``s`` puts the mean of ``A·translations`` (over all given clusters, frames
    selected by ``weights`` masks if given) at ``center``. One map for all clusters of a recording
    keeps their relative placement.

    Returns
    -------
    A : (3, 3) rotation
    s : (3,) shift (m)
    """
    ups = {
        "z": np.eye(3),
        "y": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),  # R_x(+90°): y → z
        "x": np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]),  # R_y(−90°): x → z
    }
    if up_axis not in ups:
        raise ValueError(f"placement up_axis must be x, y or z, got {up_axis!r}")
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    yaw = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    A = yaw @ ups[up_axis]
    if weights is None:
        allt = np.concatenate([np.asarray(t, float) for t in translations])
    else:
        allt = np.concatenate(
            [np.asarray(t, float)[np.asarray(w, bool)] for t, w in zip(translations, weights, strict=True)]
        )
    shift = np.asarray(center, float) - A @ allt.mean(axis=0)  # s = c − A·mean(t)
    return A, shift
