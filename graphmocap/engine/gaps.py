"""Poses through frames that their own planes do not fix (gaps): extrapolation and bridging (gtsam + numpy).

The smoothers' motion prior (``gtsam.WnoaMotionFactorPose3``) holds the *body* twist constant: a screw
motion. A body spinning fast while it travels (a wheel, a tool turned in the hand) has a constant
*world* velocity, which in the body frame turns at the spin rate; over a gap the screw prediction then
curls the translation onto a small circle and falls behind by the distance travelled (191 mm after
40 frames at 0.65 m/s and 1080°/s). The helpers here model rotation and translation separately, in
the world frame:

- ``R(t) = Exp(ω_w·Δt + ½ α_w·Δt²) R₀``, ``p(t) = p₀ + v_w·Δt + ½ a_w·Δt²`` (constant acceleration, the
  baseline's model), with the velocities and accelerations the smoother has estimated at its latest fixes
  (:class:`GapExtrapolator`, the zero-latency output of frames without any plane; where a frame has
  planes, the smoother's own filtered estimate, which has used them, is better);
- across a gap bracketed by fixes on both sides: a forward extrapolation from the fix before and a
  backward one from the fix after, blended (:func:`bridge_gap`, the batch initialisation), so that a
  gap in which the body turns a full turn or more starts on the right number of turns, not on the
  geodesic between the two fixes.
"""

from __future__ import annotations

from collections import deque

import gtsam
import numpy as np

__all__ = ["world_twist", "GapExtrapolator", "bridge_gap", "fix_rates"]


def world_twist(pose: gtsam.Pose3, body_twist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World-frame angular velocity (rad/s) and velocity of the body origin (m/s) of a body twist ``[ω, v]``.

    For ``T·Exp(ξ t)``: ``ω_w = R ω``, ``ṗ = R v`` (GTSAM's right perturbation).
    """
    R = pose.rotation().matrix()
    xi = np.asarray(body_twist, float)
    return R @ xi[:3], R @ xi[3:]


def _extrapolate(
    R0: np.ndarray, p0: np.ndarray, w: np.ndarray, v: np.ndarray, alpha: np.ndarray, a: np.ndarray, dt: float
) -> gtsam.Pose3:
    """``R = Exp(ω Δt + ½ α Δt²) R₀``, ``p = p₀ + v Δt + ½ a Δt²`` (world frame)."""
    R = gtsam.Rot3.Expmap(w * dt + 0.5 * alpha * dt * dt).matrix() @ R0
    return gtsam.Pose3(gtsam.Rot3(R), p0 + v * dt + 0.5 * a * dt * dt)


class GapExtrapolator:
    """Zero-latency poses through a gap, from the motion of the latest fixes.

    Call :meth:`add_fix` with the filtered state of every frame fixed by its own planes (cheap: the pose
    is stored); :meth:`predict` extrapolates with constant acceleration from a least-squares quadratic
    fit, per world axis, of the positions and of the rotation vectors ``Log(R_j R_lastᵀ)`` of the fixes
    within ``window_s`` before the newest one. A quadratic over many precise poses estimates velocity
    and acceleration far better than the filter's own newest twist (which lags the acceleration); with
    fewer than ``min_fixes`` fixes in the window the filter's twist is extrapolated at constant velocity.

    Parameters
    ----------
    window_s : float, span of fixes fitted (s)
    min_fixes : int, fixes needed in the window for the fit
    """

    def __init__(self, window_s: float = 0.1, min_fixes: int = 5) -> None:
        self.window_s = float(window_s)
        self.min_fixes = int(min_fixes)
        # (t, pose) of the recent fixes: the matrices are taken only when a gap needs the fit (add_fix runs
        # on every fixed frame of every body)
        self._fixes: deque[tuple[float, gtsam.Pose3]] = deque()
        self._twist: np.ndarray | None = None  # filtered body twist of the newest fix
        self._model: tuple | None = None  # (t0, R0, p0, ω, v, α, a) fitted lazily at the first gap frame

    def clear(self) -> None:
        """Forget every fix (the track was lost or restarted)."""
        self._fixes.clear()
        self._twist = None
        self._model = None

    @property
    def fitted(self) -> bool:
        """:meth:`predict` fits the fixes (at least ``min_fixes`` in the window), rather than extrapolating the
        filter's twist at constant velocity."""
        return len(self._fixes) >= self.min_fixes and self._twist is not None

    @property
    def last_fix_time(self) -> float | None:
        """Time (s) of the newest fix, ``None`` without one."""
        return self._fixes[-1][0] if self._fixes else None

    def add_fix(self, t: float, pose: gtsam.Pose3, body_twist: np.ndarray) -> None:
        """Record the filtered pose and body twist of a frame fixed by its own planes at time ``t`` (s)."""
        self._fixes.append((float(t), pose))
        while self._fixes[0][0] < t - self.window_s - 1e-12:
            self._fixes.popleft()
        self._twist = body_twist
        self._model = None

    def _fit(self) -> tuple:
        fixes = [(t, *_rotation_translation(pose)) for t, pose in self._fixes]  # (t, R, p)
        t0, R0, p0 = fixes[-1]
        twist = np.asarray(self._twist, float)
        if len(fixes) < self.min_fixes:
            w, v = world_twist(gtsam.Pose3(gtsam.Rot3(R0), p0), twist)
            return t0, R0, p0, w, v, np.zeros(3), np.zeros(3)
        tau = np.array([f[0] for f in fixes]) - t0
        P = np.array([f[2] for f in fixes]) - p0
        # rotation vectors of the fixes relative to the newest one (world frame): R_j = Exp(θ_j) R0
        TH = np.array([gtsam.Rot3.Logmap(gtsam.Rot3(f[1] @ R0.T)) for f in fixes])
        A = np.stack([np.ones_like(tau), tau, 0.5 * tau**2], axis=1)  # y(τ) = y0 + ẏ τ + ½ ÿ τ²
        cp, *_ = np.linalg.lstsq(A, P, rcond=None)
        cr, *_ = np.linalg.lstsq(A, TH, rcond=None)
        R_fit = gtsam.Rot3.Expmap(cr[0]).matrix() @ R0
        return t0, R_fit, p0 + cp[0], cr[1], cp[1], cr[2], cp[2]

    def predict(self, t: float) -> gtsam.Pose3 | None:
        """Pose at time ``t`` (s) extrapolated from the fixes; ``None`` without a fix."""
        if not self._fixes or self._twist is None:
            return None
        if self._model is None:
            self._model = self._fit()
        t0, R0, p0, w, v, alpha, a = self._model
        return _extrapolate(R0, p0, w, v, alpha, a, t - t0)


def _rates_between(pa: gtsam.Pose3, pb: gtsam.Pose3, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """World angular velocity and velocity from two poses ``dt`` apart (finite differences)."""
    Ra, Rb = pa.rotation().matrix(), pb.rotation().matrix()
    w = gtsam.Rot3.Logmap(gtsam.Rot3(Rb @ Ra.T)) / dt  # R_b = Exp(ω dt) R_a
    return w, (pb.translation() - pa.translation()) / dt


def bridge_gap(
    times: np.ndarray,
    pose_a: gtsam.Pose3,
    pose_b: gtsam.Pose3,
    rates_a: tuple[np.ndarray, np.ndarray] | None,
    rates_b: tuple[np.ndarray, np.ndarray] | None,
    t_a: float,
    t_b: float,
) -> list[gtsam.Pose3]:
    """Initial poses at ``times`` (s, inside ``(t_a, t_b)``) between the fixes ``pose_a`` and ``pose_b``.

    Rotation: the forward extrapolation ``Exp(ω_a (t − t_a)) R_a`` and the backward one
    ``Exp(−ω_b (t_b − t)) R_b``, blended on the geodesic between them with weight ``s = (t − t_a)/(t_b − t_a)``;
    translation: the cubic Hermite curve through ``p_a``, ``p_b`` with tangents ``v_a``, ``v_b``. A side
    without rates (no fix next to it) takes the mean rates over the gap (the geodesic / the straight line).

    Parameters
    ----------
    times : (K,) frame times inside the gap
    pose_a, pose_b : the fixes before and after the gap
    rates_a, rates_b : ``(ω_w, v_w)`` world angular velocity (rad/s) and velocity (m/s) at each fix, or None
    t_a, t_b : their times (s)
    """
    T = t_b - t_a
    mean = _rates_between(pose_a, pose_b, T)
    wa, va = rates_a if rates_a is not None else mean
    wb, vb = rates_b if rates_b is not None else mean
    Ra, Rb = pose_a.rotation().matrix(), pose_b.rotation().matrix()
    pa, pb = pose_a.translation(), pose_b.translation()
    out = []
    for t in np.asarray(times, float):
        s = (t - t_a) / T
        Rf = gtsam.Rot3(gtsam.Rot3.Expmap(wa * (t - t_a)).matrix() @ Ra)
        Rbk = gtsam.Rot3(gtsam.Rot3.Expmap(-wb * (t_b - t)).matrix() @ Rb)
        R = Rf.compose(gtsam.Rot3.Expmap(s * gtsam.Rot3.Logmap(Rf.between(Rbk))))  # Rf·Exp(s·Log(Rfᵀ Rb))
        # cubic Hermite: h00 p_a + h10 T v_a + h01 p_b + h11 T v_b
        h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
        p = h00 * pa + h10 * T * va + h01 * pb + h11 * T * vb
        out.append(gtsam.Pose3(R, p))
    return out


def fix_rates(
    poses: list, ok: np.ndarray, times: np.ndarray, k: int, side: int
) -> tuple[np.ndarray, np.ndarray] | None:
    """Rates at fix ``k`` from it and its neighbour on ``side`` (−1: the frame before, +1: after), when that
    neighbour is a fix too; else ``None``."""
    j = k + side
    if j < 0 or j >= len(poses) or not ok[j] or poses[j] is None or poses[k] is None:
        return None
    a, b = (j, k) if side < 0 else (k, j)
    return _rates_between(poses[a], poses[b], float(times[b] - times[a]))


def _rotation_translation(pose: gtsam.Pose3) -> tuple[np.ndarray, np.ndarray]:
    """(3, 3) rotation and (3,) translation (m) of a pose (the blocks of ``pose.matrix()``)."""
    M = pose.matrix()
    return M[:3, :3].copy(), M[:3, 3].copy()
