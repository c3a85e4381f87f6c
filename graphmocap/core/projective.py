"""The ``projective`` camera kind: a 1D projective sensor, a 2×4 matrix up to scale (7 DoF), plus distortion.

Model
-----
A world point ``X`` (homogeneous ``X̃ = [X, 1]``) gives the ideal reading ``u* = p₁·X̃ / p₂·X̃`` (``p₁``,
``p₂`` the rows of the matrix ``P``); a reading ``u`` therefore defines the plane ``(p₁ − u·p₂)·X̃ = 0``
through the sensor's *focal line* (the null space of ``P``: direction ``a₁ × a₂`` with ``a₁``, ``a₂`` the
first three entries of the rows). Points with ``p₂·X̃ > 0`` are in front; :func:`normalise_matrix` fixes
the sign and scale (``‖P‖_F = 1``).

A pixel :class:`~graphmocap.core.model.LinearCamera` is the special case ``P = K [Rᵀ | −Rᵀc]`` with
``K = [[f, 0, u0], [0, 0, 1]]`` (:meth:`ProjectiveCamera.from_linear`).

Distortion (optional, evaluated at a point estimate)
----------------------------------------------------
With ``t = (u* − center)/scale`` and ``v`` the point's coordinate along the focal line over its depth
(``v = d̂·(X − c) / (p₂·X̃/‖a₂‖)``, ``= q_y/q_z`` for a pixel camera)::

    u = u* + scale · (k1·t³ + k2·t⁵ + curve·v²)

``curve`` is the bow of a cylindrical-lens sensor (a straight line images as a curve: the reading shifts with
where along the focal line the point lies, like the Lighthouse ``curve`` term). Planes from readings then
depend on the point: :meth:`ProjectiveCamera.plane_of` takes an optional point estimate (without one it
evaluates the distortion at ``v = 0``) and inverts the distortion by fixed-point iteration.

Units: readings in the sensor's units ("px"), points in metres.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "PROJECTIVE_KIND",
    "DISTORTION_KEYS",
    "ProjectiveCamera",
    "normalise_matrix",
    "linear_camera_matrix",
]

PROJECTIVE_KIND = "projective"
#: Distortion coefficients (dimensionless) and their reference values ``center``/``scale`` (reading units).
DISTORTION_KEYS = ("k1", "k2", "curve")
_UNDISTORT_ITERATIONS = 8


def normalise_matrix(P: np.ndarray, points: np.ndarray | None = None) -> np.ndarray:
    """``P / ‖P‖_F`` with the sign that puts ``points`` (N, 3) in front (``p₂·X̃ > 0`` for most of them).

    Without points, the sign makes the largest-magnitude entry of ``p₂`` positive.
    """
    P = np.asarray(P, float).reshape(2, 4)
    P = P / np.linalg.norm(P)  # ‖P‖_F = 1
    if points is not None and len(points):
        depth = np.asarray(points, float) @ P[1, :3] + P[1, 3]  # p₂·X̃
        if np.sum(depth > 0) < np.sum(depth < 0):
            P = -P
    elif P[1, np.argmax(np.abs(P[1]))] < 0:
        P = -P
    return P


def linear_camera_matrix(position: np.ndarray, rotation: np.ndarray, f: float, u0: float) -> np.ndarray:
    """The 2×4 matrix ``K [Rᵀ | −Rᵀc]``, ``K = [[f, 0, u0], [0, 0, 1]]``, of a pixel linear camera (not normalised)."""
    R = np.asarray(rotation, float).reshape(3, 3)
    c = np.asarray(position, float).reshape(3)
    K = np.array([[f, 0.0, u0], [0.0, 0.0, 1.0]])
    return K @ np.hstack([R.T, -(R.T @ c)[:, None]])  # P = K [Rᵀ | −Rᵀc]


@dataclass(frozen=True)
class ProjectiveCamera:
    """A 1D projective sensor (see the module docstring).

    Attributes
    ----------
    id : int
    matrix : (2, 4) ``P`` (any scale; sign such that points in front have ``p₂·X̃ > 0``)
    distortion : dict with ``center``, ``scale`` (reading units) and any of ``k1``, ``k2``, ``curve``
    noise_px : float, reading noise (1σ, reading units)
    reading_min, reading_max : readings outside ``[min, max)`` are not seen
    max_range_m : points deeper than this (m, along the sensor's axis) are not seen
    """

    id: int
    matrix: np.ndarray
    distortion: dict = field(default_factory=dict)
    noise_px: float = 0.0
    reading_min: float = -np.inf
    reading_max: float = np.inf
    max_range_m: float = np.inf
    kind: str = field(default=PROJECTIVE_KIND, init=False)

    def __post_init__(self) -> None:
        P = np.asarray(self.matrix, float).reshape(2, 4)
        if not np.all(np.isfinite(P)):
            raise ValueError(f"projective camera {self.id}: non-finite matrix")
        A = P[:, :3]
        if np.linalg.norm(np.cross(A[0], A[1])) <= 1e-12 * np.linalg.norm(A) ** 2:
            raise ValueError(f"projective camera {self.id}: rows a₁, a₂ are parallel (no focal line)")
        object.__setattr__(self, "matrix", P)
        dist = {k: float(v) for k, v in dict(self.distortion or {}).items()}
        bad = sorted(set(dist) - set(DISTORTION_KEYS) - {"center", "scale"})
        if bad:
            raise ValueError(f"projective camera {self.id}: unknown distortion term(s) {bad}")
        if "scale" in dist and not dist["scale"] > 0:
            raise ValueError(f"projective camera {self.id}: distortion scale must be > 0")
        object.__setattr__(self, "distortion", dist)

    # ------------------------------------------------------------------ geometry
    @classmethod
    def from_linear(cls, cam, distortion: dict | None = None) -> ProjectiveCamera:
        """The projective twin of a pixel :class:`~graphmocap.core.model.LinearCamera` (same readings, same planes)."""
        P = linear_camera_matrix(cam.position, cam.rotation, cam.focal_length_px, cam.principal_point_px)
        return cls(
            int(cam.id),
            P / np.linalg.norm(P),  # K[Rᵀ|−Rᵀc] already has p₂·X̃ = q_z > 0 in front
            dict(distortion or {}),
            float(cam.noise_px),
            0.0,
            float(cam.pixels),
            float(cam.max_range_m),
        )

    @property
    def has_distortion(self) -> bool:
        return any(self.distortion.get(k, 0.0) != 0.0 for k in DISTORTION_KEYS)

    def focal_line(self) -> tuple[np.ndarray, np.ndarray]:
        """The focal line: its point nearest the origin ``c`` (3,) m and unit direction ``d̂ = a₁ × a₂ / ‖·‖``."""
        A, b = self.matrix[:, :3], self.matrix[:, 3]
        d = np.cross(A[0], A[1])
        c = -np.linalg.pinv(A) @ b  # min-norm solution of A c = −b
        return c, d / np.linalg.norm(d)

    def depth(self, points: np.ndarray) -> np.ndarray:
        """(N,) depth ``p₂·X̃ / ‖a₂‖`` (m): positive in front, ``q_z`` for a pixel camera."""
        P = self.matrix
        return (np.asarray(points, float).reshape(-1, 3) @ P[1, :3] + P[1, 3]) / np.linalg.norm(P[1, :3])

    def ideal_reading(self, points: np.ndarray) -> np.ndarray:
        """(N,) undistorted readings ``u* = p₁·X̃ / p₂·X̃`` (NaN where ``p₂·X̃ = 0``)."""
        X = np.asarray(points, float).reshape(-1, 3)
        num = X @ self.matrix[0, :3] + self.matrix[0, 3]
        den = X @ self.matrix[1, :3] + self.matrix[1, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(den != 0, num / den, np.nan)  # u* = p₁·X̃ / p₂·X̃

    def along(self, points: np.ndarray) -> np.ndarray:
        """(N,) coordinate along the focal line over depth, ``v = d̂·(X − c) / depth`` (``q_y/q_z`` for a pixel camera)."""
        c, d = self.focal_line()
        X = np.asarray(points, float).reshape(-1, 3)
        with np.errstate(divide="ignore", invalid="ignore"):
            return ((X - c) @ d) / self.depth(X)  # v = d̂·(X − c) / depth

    def distortion_of(self, u_ideal: np.ndarray, v: np.ndarray | float = 0.0) -> np.ndarray:
        """(N,) reading shift ``scale·(k1 t³ + k2 t⁵ + curve v²)``, ``t = (u* − center)/scale``."""
        g = self.distortion
        s = g.get("scale", 1.0)
        t = (np.asarray(u_ideal, float) - g.get("center", 0.0)) / s
        v = np.asarray(v, float)
        return s * (g.get("k1", 0.0) * t**3 + g.get("k2", 0.0) * t**5 + g.get("curve", 0.0) * v * v)

    def reading_of(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Readings (with distortion) and visibility of (N, 3) world points.

        Returns
        -------
        u : (N,) readings (NaN behind the sensor)
        visible : (N,) bool: in front, ``reading_min <= u < reading_max``, depth ``<= max_range_m``
        """
        X = np.asarray(points, float).reshape(-1, 3)
        depth = self.depth(X)
        u = self.ideal_reading(X)
        if self.has_distortion:
            u = u + self.distortion_of(u, self.along(X))  # u = u* + Δ(u*, v)
        u = np.where(depth > 0, u, np.nan)
        with np.errstate(invalid="ignore"):
            visible = (depth > 0) & (u >= self.reading_min) & (u < self.reading_max) & (depth <= self.max_range_m)
        return u, visible

    def undistort(self, u: np.ndarray, points: np.ndarray | None = None) -> np.ndarray:
        """(N,) ideal readings ``u*`` with ``u* + Δ(u*, v) = u``, ``v`` at the point estimates (or 0)."""
        u = np.asarray(u, float).reshape(-1)
        if not self.has_distortion:
            return u.copy()
        v = 0.0 if points is None else self.along(points)
        ui = u.copy()
        for _ in range(_UNDISTORT_ITERATIONS):  # fixed point u* ← u − Δ(u*, v) (|∂Δ/∂u*| ≪ 1)
            ui = u - self.distortion_of(ui, v)
        return ui

    def plane_of(self, u: np.ndarray, points: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """World planes ``n·p = d`` of readings ``u`` (N,).

        Parameters
        ----------
        u : (N,) readings
        points : (N, 3) point estimates (m) at which the distortion is evaluated; None: ``v = 0``

        Returns
        -------
        normals : (N, 3) unit normals, offsets : (N,) m
        """
        ui = self.undistort(u, points)
        P = self.matrix
        pi = P[0][None, :] - ui[:, None] * P[1][None, :]  # π = p₁ − u*·p₂, π·X̃ = 0
        norm = np.linalg.norm(pi[:, :3], axis=1)
        return pi[:, :3] / norm[:, None], -pi[:, 3] / norm  # n = π₁₋₃/‖·‖, d = −π₄/‖·‖

    def plane_sigma(self, points: np.ndarray, noise_px: float | None = None) -> np.ndarray:
        """Plane-distance sigma (m) at (N, 3) points: ``σ_u·|p₂·X̃| / ‖a₁ − u*·a₂‖`` (first order in ``σ_u``)."""
        s = self.noise_px if noise_px is None else noise_px
        X = np.asarray(points, float).reshape(-1, 3)
        P = self.matrix
        ui = self.ideal_reading(X)
        den = np.abs(X @ P[1, :3] + P[1, 3])
        a = P[0, :3][None, :] - ui[:, None] * P[1, :3][None, :]
        return s * den / np.linalg.norm(a, axis=1)  # σ = σ_u |p₂·X̃| / ‖a₁ − u a₂‖

    def nominal_plane_sigma(self, range_m: float) -> float:
        """Plane sigma (m) of a reading at ``range_m`` on the sensor's axis: ``σ_u·r·‖a₂‖ / min_u ‖a₁ − u a₂‖``
        (``σ_u·r/f`` for a pixel camera)."""
        a1, a2 = self.matrix[0, :3], self.matrix[1, :3]
        perp = a1 - (a1 @ a2) / (a2 @ a2) * a2  # a₁ − u_c a₂ at u_c = a₁·a₂/‖a₂‖²
        return float(self.noise_px * range_m * np.linalg.norm(a2) / np.linalg.norm(perp))
