"""True rigid-body motions: smooth synthetic ones and sampled (recorded) ones.

A motion maps times (s) to poses ``x_world = R(t) x_body + t(t)``: :meth:`poses` returns
translations ``(F, 3)`` in metres and rotations ``(F, 3, 3)`` (body → world).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from graphmocap.core.geometry import canonical_quat, quat_to_rotmat, rotmat_to_quat, skew, so3_exp, so3_log

__all__ = ["Motion", "SyntheticMotion", "SampledMotion", "pose7", "slerp", "lowpass_poses"]


class Motion(Protocol):
    """Anything that gives the true pose at arbitrary times."""

    def poses(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Translations ``(F, 3)`` (m) and rotations ``(F, 3, 3)`` (body → world) at ``times`` ``(F,)`` (s)."""
        ...


def pose7(translations: np.ndarray, rotations: np.ndarray) -> np.ndarray:
    """Stack ``(F, 3)`` translations and ``(F, 3, 3)`` rotations into ``(F, 7)`` ``[tx, ty, tz, qx, qy, qz, qw]``."""
    return np.concatenate([np.asarray(translations, float), rotmat_to_quat(rotations)], axis=1)


def slerp(q0: np.ndarray, q1: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation of ``[qx, qy, qz, qw]`` quaternions, row-wise.

    Parameters
    ----------
    q0, q1 : (N, 4) unit quaternions
    s : (N,) interpolation fractions in [0, 1]

    Returns
    -------
    (N, 4) unit quaternions on the shorter arc from ``q0`` to ``q1``.
    """
    q0 = np.asarray(q0, float)
    q1 = np.asarray(q1, float).copy()
    s = np.asarray(s, float)[:, None]
    dot = np.sum(q0 * q1, axis=1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)  # shorter arc
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_t = np.sin(theta)
    near = sin_t < 1e-9
    safe = np.where(near, 1.0, sin_t)
    w0 = np.where(near, 1.0 - s, np.sin((1.0 - s) * theta) / safe)  # q = sin((1−s)θ)/sinθ q0 + sin(sθ)/sinθ q1
    w1 = np.where(near, s, np.sin(s * theta) / safe)
    q = w0 * q0 + w1 * q1
    return q / np.linalg.norm(q, axis=1, keepdims=True)


@dataclass(frozen=True)
class SyntheticMotion:
    """Smooth synthetic motion: sums of sines in translation, composed spins plus a wobble in rotation.

    ``t(t) = center + Σ_k A_k ⊙ sin(2π f_k t + φ_k)``;
    ``R(t) = R0 · Π_s exp(ω_s t â_s) · exp(θ_w sin(2π f_w t + φ_w) b̂)``.
    With spin rates of a fraction of a turn per second the body turns through full turns
    (far beyond the ±90° a ``|P| = sin φ`` parameterisation covers).

    Attributes
    ----------
    center : (3,) mean position (m)
    amplitude : (K, 3) sine amplitudes (m)
    freq_hz : (K, 3) sine frequencies (Hz)
    phase : (K, 3) sine phases (rad)
    R0 : (3, 3) initial rotation
    spin_axes : (S, 3) unit spin axes (body frame, applied left to right)
    spin_rates : (S,) spin rates (rad/s)
    wobble_axis : (3,) unit wobble axis
    wobble_amp : wobble amplitude (rad)
    wobble_hz : wobble frequency (Hz)
    wobble_phase : wobble phase (rad)
    """

    center: np.ndarray
    amplitude: np.ndarray
    freq_hz: np.ndarray
    phase: np.ndarray
    R0: np.ndarray
    spin_axes: np.ndarray
    spin_rates: np.ndarray
    wobble_axis: np.ndarray
    wobble_amp: float
    wobble_hz: float
    wobble_phase: float

    @classmethod
    def random(
        cls,
        rng: np.random.Generator,
        *,
        center: Sequence[float] = (0.0, 0.0, 1.0),
        amplitude_m: Sequence[float] = (0.4, 0.4, 0.25),
        freq_hz: Sequence[float] = (0.08, 0.35),
        n_sines: int = 2,
        spin_turns_per_s: Sequence[float] = (0.25, 0.1),
        wobble_deg: float = 30.0,
        wobble_hz: float = 0.3,
    ) -> SyntheticMotion:
        """Draw a motion.

        Parameters
        ----------
        rng : random generator (axes, phases, frequencies, initial rotation)
        center : (3,) mean position (m)
        amplitude_m : (3,) peak excursion per axis (m); split evenly over the ``n_sines`` components
        freq_hz : (lo, hi) range the sine frequencies are drawn from (Hz)
        n_sines : sine components per axis
        spin_turns_per_s : spin rates (turns/s), one random axis each
        wobble_deg : wobble amplitude (deg) about a further random axis
        wobble_hz : wobble frequency (Hz)
        """
        amp = np.tile(np.asarray(amplitude_m, float) / n_sines, (n_sines, 1))
        f = rng.uniform(freq_hz[0], freq_hz[1], size=(n_sines, 3))
        ph = rng.uniform(0.0, 2.0 * np.pi, size=(n_sines, 3))
        R0 = so3_exp(_unit(rng.normal(size=3)) * rng.uniform(0.0, np.pi))
        rates = 2.0 * np.pi * np.asarray(spin_turns_per_s, float).reshape(-1)
        axes = np.array([_unit(rng.normal(size=3)) for _ in rates]).reshape(-1, 3)
        return cls(
            center=np.asarray(center, float),
            amplitude=amp,
            freq_hz=f,
            phase=ph,
            R0=R0,
            spin_axes=axes,
            spin_rates=rates,
            wobble_axis=_unit(rng.normal(size=3)),
            wobble_amp=float(np.radians(wobble_deg)),
            wobble_hz=float(wobble_hz),
            wobble_phase=float(rng.uniform(0.0, 2.0 * np.pi)),
        )

    def poses(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Translations ``(F, 3)`` and rotations ``(F, 3, 3)`` at ``times`` ``(F,)`` (s)."""
        t = np.asarray(times, float).reshape(-1)
        arg = 2.0 * np.pi * self.freq_hz[None] * t[:, None, None] + self.phase[None]  # (F, K, 3)
        trans = self.center + np.sum(self.amplitude[None] * np.sin(arg), axis=1)  # t = c + Σ A sin(2πft+φ)
        R = np.broadcast_to(self.R0, (len(t), 3, 3))
        for axis, rate in zip(self.spin_axes, self.spin_rates, strict=True):
            R = R @ so3_exp((rate * t)[:, None] * axis)  # compose spins: R ← R·exp(ω t â)
        wob = self.wobble_amp * np.sin(2.0 * np.pi * self.wobble_hz * t + self.wobble_phase)
        R = R @ so3_exp(wob[:, None] * self.wobble_axis)
        return trans, R


@dataclass(frozen=True)
class SampledMotion:
    """A motion given by samples (e.g. fitted to a recording), interpolated in between.

    ``interpolation="cubic"`` (default): a C¹ cubic Hermite curve through the samples, translation in the
    world frame and rotation on the manifold (``R(τ) = R_i·Exp(h(τ))``), with each sample's velocity the
    derivative of the parabola through it and its two neighbours. A physical motion has a continuous
    velocity; the piecewise-linear path (``"linear"``: linear translation, slerp) bends at every sample, an
    impulsive acceleration of ``Δv/Δt`` there, so a marker measured between samples (sequential strobing) sat
    up to ``|Δv|·Δt/8`` off any smooth path — 0.9 mm at the 70 Hz head recording's 4 g peaks, 9× its plane
    noise. Outside the samples the cubic curve goes on at the end interval's rates (the late markers of a
    strobed last frame); ``"linear"`` clamps to the first / last sample.

    Attributes
    ----------
    times : (F,) increasing sample times (s)
    translations : (F, 3) (m)
    quats : (F, 4) ``[qx, qy, qz, qw]`` (body → world)
    interpolation : ``"cubic"`` or ``"linear"``
    """

    times: np.ndarray
    translations: np.ndarray
    quats: np.ndarray
    interpolation: str = "cubic"

    def __post_init__(self) -> None:
        t = np.asarray(self.times, float).reshape(-1)
        tr = np.asarray(self.translations, float).reshape(-1, 3)
        q = np.asarray(self.quats, float)
        if q.ndim == 3:
            q = rotmat_to_quat(q)
        q = canonical_quat(q.reshape(-1, 4))
        if not (len(t) == len(tr) == len(q)) or len(t) == 0:
            raise ValueError("SampledMotion: times, translations and quats must have the same non-zero length")
        if np.any(np.diff(t) <= 0):
            raise ValueError("SampledMotion: times must increase")
        if not (np.all(np.isfinite(tr)) and np.all(np.isfinite(q))):
            raise ValueError("SampledMotion: non-finite samples (interpolate gaps first)")
        if self.interpolation not in ("cubic", "linear"):
            raise ValueError(f"SampledMotion: interpolation must be 'cubic' or 'linear', got {self.interpolation!r}")
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "translations", tr)
        object.__setattr__(self, "quats", q)

    def poses(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Translations ``(N, 3)`` and rotations ``(N, 3, 3)`` at ``times`` ``(N,)`` (s)."""
        t = np.clip(np.asarray(times, float).reshape(-1), self.times[0], self.times[-1])
        if self.interpolation == "cubic" and len(self.times) > 1:
            return self._extrapolated(np.asarray(times, float).reshape(-1), *self._inside(t))
        return self._inside(t)

    def _inside(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Poses at times ``t`` (N,) within the samples."""
        if len(self.times) == 1:
            return np.repeat(self.translations, len(t), 0), np.repeat(quat_to_rotmat(self.quats), len(t), 0)
        i = np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, len(self.times) - 2)
        s = (t - self.times[i]) / (self.times[i + 1] - self.times[i])
        if self.interpolation == "linear":
            trans = (1.0 - s)[:, None] * self.translations[i] + s[:, None] * self.translations[i + 1]  # linear
            return trans, quat_to_rotmat(slerp(self.quats[i], self.quats[i + 1], s))
        return self._cubic(i, s)

    def _extrapolated(self, times: np.ndarray, trans: np.ndarray, rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``trans``/``rot`` at the clamped ``times``, moved on at the end samples' rates where ``times`` lie
        outside the samples (a strobed marker measured after the last sample: the body does not stop there)."""
        for end, out in ((0, times < self.times[0]), (-1, times > self.times[-1])):
            if out.any():
                dt = self.times[1] - self.times[0] if end == 0 else self.times[-1] - self.times[-2]
                a, b = (0, 1) if end == 0 else (-2, -1)
                R = quat_to_rotmat(self.quats[[a, b]])
                w = so3_log(R[0].T @ R[1]) / dt  # body rate of the end interval
                v = (self.translations[b] - self.translations[a]) / dt
                d = times[out] - self.times[end]
                trans[out] = self.translations[end] + d[:, None] * v  # p = p_end + v·Δ
                rot[out] = R[end] @ so3_exp(d[:, None] * w)  # R = R_end Exp(ω Δ)
        return trans, rot

    def _cubic(self, i: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """C¹ cubic Hermite pose at fraction ``s`` (N,) of the intervals ``i`` (N,)."""
        dt = np.diff(self.times)
        R = quat_to_rotmat(self.quats)
        phi = so3_log(np.einsum("fba,fbc->fac", R[:-1], R[1:]))  # body-frame increment: R_{i+1} = R_i Exp(φ_i)
        v = _sample_rates(dt, np.diff(self.translations, axis=0) / dt[:, None])  # (F, 3) m/s, world
        w = _sample_rates(dt, phi / dt[:, None])  # (F, 3) rad/s, body
        h = dt[i][:, None]
        s2, s3 = (s * s)[:, None], (s * s * s)[:, None]
        h00, h10, h01, h11 = 2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s[:, None], -2 * s3 + 3 * s2, s3 - s2  # Hermite basis
        p = self.translations
        trans = h00 * p[i] + h10 * h * v[i] + h01 * p[i + 1] + h11 * h * v[i + 1]
        # R(τ) = R_i Exp(h(τ)), h(0) = 0, h(1) = φ_i, h'(0) = ω_i Δt, h'(1) = J_r(φ_i)⁻¹ ω_{i+1} Δt: the body
        # rate J_r(h)·h'/Δt then equals the sample's rate at both ends
        w_end = np.einsum("nab,nb->na", _right_jacobian_inverse(phi[i]), w[i + 1])
        rot = h10 * h * w[i] + h01 * phi[i] + h11 * h * w_end
        return trans, R[i] @ so3_exp(rot)


def _sample_rates(dt: np.ndarray, slopes: np.ndarray) -> np.ndarray:
    """(F, 3) rate at each sample: the derivative of the parabola through it and its neighbours.

    ``slopes`` (F−1, 3) are the interval rates, ``dt`` (F−1,) the interval lengths; the end samples take
    their interval's rate.
    """
    out = np.empty((len(dt) + 1, 3))
    out[0], out[-1] = slopes[0], slopes[-1]
    a, b = dt[:-1, None], dt[1:, None]
    out[1:-1] = (b * slopes[:-1] + a * slopes[1:]) / (a + b)  # ṗ_i = (Δt₊ s₋ + Δt₋ s₊)/(Δt₋ + Δt₊)
    return out


def _right_jacobian_inverse(phi: np.ndarray) -> np.ndarray:
    """(N, 3, 3) ``J_r(φ)⁻¹ = I + ½[φ]× + (1/θ² − (1 + cos θ)/(2θ sin θ))[φ]×²`` of (N, 3) rotation vectors."""
    theta = np.linalg.norm(phi, axis=1)[:, None, None]
    K = skew(phi)
    small = theta < 1e-6
    safe = np.where(small, 1.0, theta)
    c = np.where(small, 1.0 / 12.0, 1.0 / safe**2 - (1.0 + np.cos(safe)) / (2.0 * safe * np.sin(safe)))
    return np.eye(3) + 0.5 * K + c * (K @ K)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def lowpass_poses(
    rate_hz: float, translations: np.ndarray, rotations: np.ndarray, cutoff_hz: float
) -> tuple[np.ndarray, np.ndarray]:
    """Zero-phase Gaussian low-pass of a sampled pose trajectory (−3 dB at ``cutoff_hz``).

    Translations are averaged directly; rotations on the manifold, around each sample:
    ``R_s(k) = R(k)·Exp(Σ_j g_j Log(R(k)ᵀ R(k+j)))``. Ends are handled by clamping the index.

    Parameters
    ----------
    rate_hz : sample rate (Hz)
    translations : (F, 3) m
    rotations : (F, 3, 3)
    cutoff_hz : −3 dB frequency (Hz) of the Gaussian, ``σ_t = sqrt(2 ln 2)/(2π f_c)``

    Returns
    -------
    (F, 3) translations, (F, 3, 3) rotations
    """
    t = np.asarray(translations, float)
    R = np.asarray(rotations, float)
    F = t.shape[0]
    sigma = np.sqrt(2.0 * np.log(2.0)) / (2.0 * np.pi * float(cutoff_hz)) * float(rate_hz)  # in samples
    if sigma < 0.3 or F < 3:
        return t.copy(), R.copy()
    half = int(np.ceil(3.0 * sigma))
    offs = np.arange(-half, half + 1)
    g = np.exp(-0.5 * (offs / sigma) ** 2)
    g /= g.sum()
    k = np.arange(F)
    t_s = np.zeros_like(t)
    w = np.zeros((F, 3))
    Rt = np.swapaxes(R, 1, 2)
    for gj, j in zip(g, offs, strict=True):
        idx = np.clip(k + j, 0, F - 1)
        t_s += gj * t[idx]
        w += gj * so3_log(Rt @ R[idx])
    return t_s, R @ so3_exp(w)
