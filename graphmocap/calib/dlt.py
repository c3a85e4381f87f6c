"""Direct linear transform of a 1D projective sensor: the 2×4 matrix from (3D point, reading) pairs.

Each pair gives one linear equation in the 8 entries of ``P`` (rows ``p₁``, ``p₂``)::

    u = p₁·X̃ / p₂·X̃   ⇔   [X̃ᵀ, −u·X̃ᵀ] · vec(P) = 0

so ``N ≥ 7`` pairs in general position fix ``P`` up to scale (7 DoF): the right singular vector of the
smallest singular value. Points and readings are normalised first (Hartley: centroid at the origin, mean
distance √3; readings centred and scaled to unit spread), which keeps the system well conditioned.
Coplanar points are degenerate (a second null vector: ``pᵢ + λᵢ·π`` with ``π`` their plane), and so are
fewer than 7 pairs: both raise :class:`DegenerateCalibration`.
"""

from __future__ import annotations

import numpy as np

from graphmocap.core.projective import normalise_matrix

__all__ = ["DegenerateCalibration", "dlt_projective", "DLT_MIN_PAIRS"]

DLT_MIN_PAIRS = 7
#: Ratio of the two smallest singular values below which the null space is taken as two-dimensional.
_DEGENERATE_RATIO = 1e-6


class DegenerateCalibration(ValueError):
    """The data cannot fix the parameters (too few pairs, coplanar points, a sensor that saw nothing, ...)."""


def _point_normaliser(X: np.ndarray) -> np.ndarray:
    """4×4 similarity taking ``X`` (N, 3) to centroid 0 and mean distance √3."""
    c = X.mean(axis=0)
    s = np.sqrt(3.0) / max(np.mean(np.linalg.norm(X - c, axis=1)), 1e-300)
    T = np.eye(4)
    T[:3, :3] *= s
    T[:3, 3] = -s * c  # X' = s (X − c)
    return T


def dlt_projective(points: np.ndarray, readings: np.ndarray) -> np.ndarray:
    """The 2×4 matrix of a 1D projective sensor from pairs, normalised by :func:`normalise_matrix`.

    Parameters
    ----------
    points : (N, 3) world points (m)
    readings : (N,) readings (sensor units)

    Returns
    -------
    (2, 4) ``P`` with ``‖P‖_F = 1`` and ``p₂·X̃ > 0`` for most points

    Raises
    ------
    DegenerateCalibration
        Fewer than 7 finite pairs, or a null space of dimension > 1 (e.g. coplanar points).
    """
    X = np.asarray(points, float).reshape(-1, 3)
    u = np.asarray(readings, float).reshape(-1)
    ok = np.all(np.isfinite(X), axis=1) & np.isfinite(u)
    X, u = X[ok], u[ok]
    if X.shape[0] < DLT_MIN_PAIRS:
        raise DegenerateCalibration(f"{X.shape[0]} pairs; a 1D projective sensor needs at least {DLT_MIN_PAIRS}")
    T = _point_normaliser(X)
    um, us = float(np.mean(u)), float(np.std(u))
    us = us if us > 0 else 1.0
    Tu = np.array([[1.0 / us, -um / us], [0.0, 1.0]])  # [u', 1] = Tu [u, 1]
    Xh = np.hstack([X, np.ones((X.shape[0], 1))]) @ T.T  # X̃' = T X̃
    un = (u - um) / us
    A = np.hstack([Xh, -un[:, None] * Xh])  # [X̃'ᵀ, −u'·X̃'ᵀ]·vec(P') = 0
    _, s, Vt = np.linalg.svd(A, full_matrices=False)
    if s[-2] <= _DEGENERATE_RATIO * s[0]:
        raise DegenerateCalibration(
            f"the pairs leave the matrix undetermined (singular values {s[-2]:.3g}, {s[-1]:.3g} of {s[0]:.3g}; "
            "are the points coplanar?)"
        )
    Pn = Vt[-1].reshape(2, 4)
    P = np.linalg.solve(Tu, Pn) @ T  # P = Tu⁻¹ P' T
    return normalise_matrix(P, X)
