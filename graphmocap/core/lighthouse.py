"""SteamVR Lighthouse base stations as one-dimensional cameras: angle readings (rad) → planes (pure numpy).

A Lighthouse rotor sweeps a laser plane through the room; the moment a photodiode sees it gives one
angle, i.e. **one plane through the station's optical centre that contains the photodiode**. Each sweep
(LH1: the X and Y rotor of a station; LH2: the two tilted planes of its one rotor) is one camera of
kind ``lighthouse``; the sweeps of one station share its pose.

Station frame (libsurvive's convention)
---------------------------------------
A world point ``p`` gives ``q = Rᵀ(p − c)`` with ``c``, ``R`` the station → world pose; the station looks
down its −Z axis (a point in front has ``q_z < 0``). The ideal planes (all calibration terms zero):

* LH1, axis 0: ``θ = −atan2(x, −z)``, normal ``(cos θ, 0, −sin θ)``;
* LH1, axis 1: ``θ = atan2(y, −z)``, normal ``(0, cos θ, sin θ)``;
* LH2, plane p: normal ``(cos θ, tan t, −sin θ)``, ``t = +π/6`` (p = 0) or ``−π/6`` (p = 1).

Factory calibration
-------------------
The measured angle is libsurvive's reprojection of the point (``survive_reproject_axis`` of
``src/survive_reproject.c`` for LH1, ``survive_reproject_axis_gen2`` of ``src/survive_reproject_gen2.c``
for LH2; re-implemented here from the equations), with seven terms per axis: ``phase``, ``tilt``,
``curve``, ``gibpha``, ``gibmag``, ``ogeephase``, ``ogeemag`` (ogee: LH2 only). Two of them keep the
surface of constant angle a plane through the centre: ``phase`` (a shift of ``θ``) and ``tilt`` (it
tilts the plane). :meth:`LighthouseCamera.plane_of` turns an angle into that *base plane* exactly
(``γ = θ + phase``):

* LH1 axis 0: ``n = (cos γ, tilt, −sin γ)``; LH1 axis 1: ``n = (−tilt, cos γ, sin γ)``;
* LH2 plane p: ``n = (cos γ, tan(tilt ± π/6), −sin γ)``.

The other terms (curve, gibbous, ogee) bend the surface; they enter as a correction
``δ(q) = θ_full(q) − θ_base(q)`` evaluated at an estimate of the photodiode's position ``q`` and
subtracted from the measured angle (:meth:`LighthouseCamera.correction`); an outer loop re-evaluates it
as the estimate improves (:mod:`graphmocap.tools.lighthouse_cal`).

Plane sigma
-----------
An angle error ``σ_θ`` turns the plane about the station's centre; at the point ``q`` on the plane it
moves it by ``σ_θ·|∂n/∂θ · q| / |n|`` metres (about ``σ_θ`` times the range).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from graphmocap.core.geometry import quat_to_rotmat

__all__ = [
    "KIND",
    "FCAL_KEYS",
    "TICKS_PER_SECOND",
    "FactoryCal",
    "LighthouseCamera",
    "reproject_angle",
    "base_normal",
    "is_lighthouse",
]

#: The ``kind`` of these cameras in ``rig.yaml``.
KIND = "lighthouse"
#: Factory calibration terms, in libsurvive's ``BaseStationCal`` order (``fcal<key>`` in its config).
FCAL_KEYS = ("phase", "tilt", "curve", "gibpha", "gibmag", "ogeephase", "ogeemag")
#: The device's timecode counter rate (ticks per second): 48 MHz.
TICKS_PER_SECOND = 48e6

_LH2_TILT = np.pi / 6.0  # the two LH2 sweep planes are tilted by ±30° (libsurvive: LINMATHPI / 6)
# libsurvive's calc_cal_series coefficients (survive_reproject_gen2.c); f[4] = f[5] = 0
_SERIES = (-8.0108022e-06, 0.0028679863, 5.3685255000000001e-06, 0.0076069798000000001, 0.0, 0.0)


@dataclass(frozen=True)
class FactoryCal:
    """The factory calibration terms of one sweep axis (radians, dimensionless for ``curve``/``tilt``)."""

    phase: float = 0.0
    tilt: float = 0.0
    curve: float = 0.0
    gibpha: float = 0.0
    gibmag: float = 0.0
    ogeephase: float = 0.0
    ogeemag: float = 0.0

    def as_dict(self) -> dict[str, float]:
        """``{key: value}`` in :data:`FCAL_KEYS` order."""
        return {k: float(getattr(self, k)) for k in FCAL_KEYS}

    def planar(self) -> FactoryCal:
        """Only the terms that keep the sweep surface a plane (``phase``, ``tilt``)."""
        return FactoryCal(phase=self.phase, tilt=self.tilt)

    @property
    def is_zero(self) -> bool:
        return all(getattr(self, k) == 0.0 for k in FCAL_KEYS)


def _series(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """libsurvive's ``calc_cal_series``: ``m`` and ``a`` of the polynomial in ``s`` (Horner steps)."""
    m = np.full_like(s, _SERIES[0])
    a = np.zeros_like(s)
    for f in _SERIES[1:]:
        a = a * s + m  # a_i = a_(i-1)·s + m_(i-1)
        m = m * s + f  # m_i = m_(i-1)·s + f_i
    return m, a


def reproject_angle(q: np.ndarray, generation: int, axis: int, cal: FactoryCal) -> np.ndarray:
    """The angle (rad) a sweep reports for station-frame points ``q`` under the calibration model.

    Parameters
    ----------
    q : (N, 3) points in the station frame (m; in front: ``q_z < 0``)
    generation : 1 (LH1) or 2 (LH2)
    axis : LH1: 0 (X rotor) or 1 (Y rotor); LH2: sweep plane 0 or 1
    cal : the axis's factory calibration (all zero: the ideal plane)

    Returns
    -------
    (N,) angles in radians
    """
    q = np.asarray(q, float).reshape(-1, 3)
    x, y, z = q[:, 0], q[:, 1], -q[:, 2]  # libsurvive passes Z = −z
    if generation == 1:
        if axis == 0:
            a, o, sgn = x, y, 1.0
        else:
            a, o, sgn = y, x, -1.0
        ang = np.pi / 2 - sgn * np.arctan2(a, z)  # ang = π/2 ∓ atan2(axis, Z)
        mag = np.sqrt(a * a + z * z)
        ang = ang - cal.phase
        ang = ang - np.arcsin(np.clip(cal.tilt * o / mag, -1.0, 1.0))  # − asin(tilt·other/|(axis, Z)|)
        ang = ang - np.cos(cal.gibpha + ang) * cal.gibmag  # − cos(gibpha + ang)·gibmag
        ang = ang + cal.curve * np.arctan2(o, z) ** 2  # + curve·atan2(other, Z)²
        return ang - np.pi / 2
    if generation != 2:
        raise ValueError(f"lighthouse generation must be 1 or 2, got {generation}")
    B = np.arctan2(z, x)
    ydeg = cal.tilt + (-1.0 if axis else 1.0) * _LH2_TILT
    tan_a = np.tan(ydeg)
    norm_xz = np.sqrt(x * x + z * z)
    asin_arg = tan_a * y / norm_xz
    s_arg = np.clip(asin_arg, -1.0, 1.0)
    sin_y, cos_y = np.sin(ydeg), np.cos(ydeg)
    sin_part = np.sin(B - np.arcsin(s_arg) + cal.ogeephase) * cal.ogeemag  # ogee term
    norm_xyz = np.sqrt(x * x + y * y + z * z)
    asin_out = np.arcsin(np.clip(y / norm_xyz / cos_y, -1.0, 1.0))
    mod, acc = _series(asin_out)
    curved = sin_part + cal.curve
    arg2 = np.clip(asin_arg + mod * curved / (cos_y - acc * curved * sin_y), -1.0, 1.0)
    out2 = np.arcsin(arg2)
    return B - out2 + np.sin(B - out2 + cal.gibpha) * cal.gibmag - cal.phase - np.pi / 2


def base_normal(theta: np.ndarray, generation: int, axis: int, cal: FactoryCal) -> np.ndarray:
    """Unit station-frame normals of the base planes (phase and tilt, exact) of angles ``theta`` (N,) rad.

    Every point ``q`` with ``reproject_angle(q, ..., cal.planar()) == θ`` satisfies ``n·q = 0``.
    """
    g = np.asarray(theta, float).reshape(-1) + cal.phase  # γ = θ + phase
    c, s = np.cos(g), np.sin(g)
    if generation == 1:
        t = np.full_like(g, cal.tilt)
        n = np.stack([c, t, -s], axis=1) if axis == 0 else np.stack([-t, c, s], axis=1)
    else:
        ta = np.full_like(g, np.tan(cal.tilt + (-1.0 if axis else 1.0) * _LH2_TILT))
        n = np.stack([c, ta, -s], axis=1)  # n = (cos γ, tan(tilt ± π/6), −sin γ)
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def is_lighthouse(camera: object) -> bool:
    """Whether ``camera`` is a :class:`LighthouseCamera` (by its ``kind``)."""
    return getattr(camera, "kind", None) == KIND


@dataclass(frozen=True)
class LighthouseCamera:
    """One sweep of a Lighthouse base station: a camera whose readings are angles (rad).

    Attributes
    ----------
    id : int, camera ID (the importer uses ``2·station + axis``)
    position : (3,) station centre ``c`` in the world (m)
    rotation : (3, 3) station → world rotation ``R`` (a ``[qx, qy, qz, qw]`` quaternion is accepted)
    generation : 1 or 2
    axis : LH1 rotor (0 = X, 1 = Y) or LH2 sweep plane (0, 1)
    station : int, the station index (sweeps of one station share its pose)
    fcal : FactoryCal of this axis
    noise_rad : float, angle noise (rad, 1σ)
    max_range_m : float, points farther than this are not seen
    fov_rad : float, half field of view of the sweep (|ideal angle| must be below it)
    """

    id: int
    position: np.ndarray
    rotation: np.ndarray
    generation: int
    axis: int
    station: int
    fcal: FactoryCal = field(default_factory=FactoryCal)
    noise_rad: float = 0.0
    max_range_m: float = np.inf
    fov_rad: float = float(np.deg2rad(60.0))

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", np.asarray(self.position, float).reshape(3))
        R = np.asarray(self.rotation, float)
        if R.shape == (4,):
            R = quat_to_rotmat(R)
        object.__setattr__(self, "rotation", R.reshape(3, 3))
        if self.generation not in (1, 2):
            raise ValueError(f"lighthouse camera {self.id}: generation must be 1 or 2, got {self.generation}")
        if self.axis not in (0, 1):
            raise ValueError(f"lighthouse camera {self.id}: axis must be 0 or 1, got {self.axis}")
        if not (np.isfinite(self.noise_rad) and self.noise_rad >= 0):
            raise ValueError(f"lighthouse camera {self.id}: noise_rad must be >= 0, got {self.noise_rad}")

    @property
    def kind(self) -> str:
        return KIND

    @property
    def noise_px(self) -> float:
        """The reading noise in the camera's reading unit — radians here (the name other code asks for)."""
        return float(self.noise_rad)

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """``q = Rᵀ(p − c)`` for (N, 3) world points → (N, 3) station-frame points."""
        return (np.asarray(points, float).reshape(-1, 3) - self.position) @ self.rotation

    def reading_of(self, points: np.ndarray, *, calibrated: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Angles (rad, with the full calibration model unless ``calibrated`` is false) and visibility.

        Returns
        -------
        angle : (N,) radians (NaN behind the station)
        visible : (N,) bool: in front (``q_z < 0``), within ``fov_rad`` of the axis, within range
        """
        q = self.to_camera(points)
        front = q[:, 2] < 0
        cal = self.fcal if calibrated else FactoryCal()
        ang = np.where(front, reproject_angle(q, self.generation, self.axis, cal), np.nan)
        ideal = reproject_angle(q, self.generation, self.axis, FactoryCal())
        rng = np.linalg.norm(q, axis=1)
        visible = front & (np.abs(ideal) < self.fov_rad) & (rng <= self.max_range_m)
        # also the other direction of the rotor must see it (the sweep covers a cone, not a half-space)
        visible &= np.abs(np.arctan2(np.hypot(q[:, 0], q[:, 1]), -q[:, 2])) < self.fov_rad
        if self.generation == 2:  # the tilted plane must reach the point: |tan(π/6)·y| < |(x, z)|
            visible &= np.abs(np.tan(_LH2_TILT) * q[:, 1]) < 0.95 * np.hypot(q[:, 0], q[:, 2])
        return ang, visible

    def correction(self, points: np.ndarray) -> np.ndarray:
        """``δ = θ_full − θ_base`` (N,) rad at (N, 3) world points: the bending the base plane leaves out."""
        q = self.to_camera(points)
        full = reproject_angle(q, self.generation, self.axis, self.fcal)
        base = reproject_angle(q, self.generation, self.axis, self.fcal.planar())
        return (full - base + np.pi) % (2 * np.pi) - np.pi  # wrapped to (−π, π]

    def plane_of(self, angle: np.ndarray, correction: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """World planes ``n·p = d`` of angles ``angle`` (N,) rad.

        Parameters
        ----------
        angle : (N,) measured angles (rad)
        correction : (N,) ``δ`` (rad) to subtract first (:meth:`correction` at the current estimate of the
            photodiode's position), or None (the base plane: phase and tilt only)

        Returns
        -------
        normals : (N, 3) unit world normals
        offsets : (N,) ``d = n·c`` (m)
        """
        theta = np.asarray(angle, float).reshape(-1)
        if correction is not None:
            theta = theta - np.asarray(correction, float).reshape(-1)  # θ_base = θ_measured − δ(q̂)
        n = base_normal(theta, self.generation, self.axis, self.fcal) @ self.rotation.T  # n = R n_s
        return n, n @ self.position  # d = n·c

    def plane_sigma(self, points: np.ndarray, noise_rad: float | None = None) -> np.ndarray:
        """Plane-distance sigma (m) of (N, 3) world points: ``σ_θ·|∂n/∂θ · q| / |n|``."""
        s = self.noise_rad if noise_rad is None else float(noise_rad)
        q = self.to_camera(points)
        theta = reproject_angle(q, self.generation, self.axis, self.fcal.planar())
        g = theta + self.fcal.phase
        c, sn = np.cos(g), np.sin(g)
        if self.generation == 1:
            # axis 0: ∂n/∂γ = (−sin γ, 0, −cos γ); axis 1: (0, −sin γ, cos γ); |n| = √(1 + tilt²)
            lever = -sn * q[:, 0] - c * q[:, 2] if self.axis == 0 else -sn * q[:, 1] + c * q[:, 2]
            norm = np.sqrt(1.0 + self.fcal.tilt**2)
        else:
            lever = -sn * q[:, 0] - c * q[:, 2]  # ∂n/∂γ = (−sin γ, 0, −cos γ)
            norm = 1.0 / np.cos(self.fcal.tilt + (-1.0 if self.axis else 1.0) * _LH2_TILT)  # |n| = 1/cos t
        return s * np.abs(lever) / norm  # σ = σ_θ |∂n/∂θ·q| / |n|

    def reading_sigma(self, nominal_range_m: float) -> float:
        """Plane sigma (m) of a reading when the point is unknown: ``noise_rad · nominal_range_m``."""
        return float(self.noise_rad) * float(nominal_range_m)


#: The 32-bit timecode counter wraps every ``2³² / 48 MHz`` ≈ 89.48 s.
TIMECODE_PERIOD_S = float(1 << 32) / TICKS_PER_SECOND


def unwrap_timecodes(
    timecode: np.ndarray, host: np.ndarray, tol_s: float = 0.25
) -> tuple[np.ndarray, np.ndarray, tuple[float, float]]:
    """Measurement times on the host clock from a device's 32-bit 48 MHz timecodes, guided by the host times.

    The counter wraps (every :data:`TIMECODE_PERIOD_S`) and real files also jump. The host time of each
    line (batched, late by a few ms) resolves the wraps: the device clock ``u = tc/48e6 + k·T`` takes the
    ``k`` that puts it nearest ``host + r₀`` (``r₀`` the circular median offset); a line fits
    ``u ≈ a + b·host`` (least squares on the lines within 1 s, then within ``tol_s``); lines whose ``u`` is
    more than ``tol_s`` from the fit disagree with the host time and are rejected.

    Parameters
    ----------
    timecode : (N,) device ticks (0 … 2³²−1)
    host : (N,) host times of the lines (s)
    tol_s : largest accepted disagreement (s)

    Returns
    -------
    time : (N,) measurement times on the host clock, ``(u − a)/b`` (s)
    ok : (N,) bool, the lines that agree with their host time
    fit : ``(a, b)``
    """
    tc_s = np.asarray(timecode, float).reshape(-1) / TICKS_PER_SECOND
    host = np.asarray(host, float).reshape(-1)
    n = tc_s.shape[0]
    if n == 0:
        return np.zeros(0), np.zeros(0, bool), (0.0, 1.0)
    T = TIMECODE_PERIOD_S
    r = (tc_s - host) % T  # offset device − host, modulo the wrap period
    centre = np.angle(np.mean(np.exp(2j * np.pi * r / T))) * T / (2 * np.pi)
    d = (r - centre + T / 2) % T - T / 2
    r0 = centre + float(np.median(d))  # circular median of the offset
    k = np.rint((host + r0 - tc_s) / T)
    u = tc_s + k * T  # unwrapped device seconds, ≈ host + r0
    ok = np.abs(u - host - r0) < 1.0
    a, b = r0, 1.0
    for tol in (1.0, tol_s, tol_s):
        if ok.sum() >= 2 and np.ptp(host[ok]) > 0:
            b, a = np.polyfit(host[ok], u[ok], 1)  # u ≈ a + b·host
        elif ok.any():
            a, b = float(np.median(u[ok] - host[ok])), 1.0
        ok = np.abs(u - (a + b * host)) < tol
    return (u - a) / b, ok, (float(a), float(b))  # t = (u − a)/b
