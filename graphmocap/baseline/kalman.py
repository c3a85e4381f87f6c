"""Constant-acceleration Kalman filters predicting the world positions of markers (filterpy model).

Each marker has the filterpy model ``KalmanFilter(dim_x=9, dim_z=3)`` with state
``[x, ẋ, ẍ, y, ẏ, ÿ, z, ż, z̈]`` (filterpy's ``order_by_dim`` layout), transition ``F`` = three blocks
``[[1, dt, dt²/2], [0, 1, dt], [0, 0, 1]]``, process noise ``Q = Q_discrete_white_noise(3, dt, var,
block_size=3)``, measurement ``z = (x, y, z)`` with ``R = r² I`` and an initial covariance
``diag(σ_p², σ_v², σ_a²)`` per axis.

All of ``F, Q, H, R, P₀`` are block-diagonal with three identical 3×3 blocks and every marker of a body is
updated at the same frames with the same ``R``, so every marker's 9×9 covariance stays block-diagonal
with one common 3×3 block. :class:`MarkerKalmanBank` therefore runs filterpy's predict/update equations
(including its Joseph-form covariance update) on that one block and on all states at once: numerically
identical to a per-marker filterpy ``KalmanFilter`` (checked in the tests), without the per-marker cost.
"""

from __future__ import annotations

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter

__all__ = ["kalman_model", "make_filterpy_filter", "MarkerKalmanBank"]


def kalman_model(dt: float, process_var: float) -> tuple[np.ndarray, np.ndarray]:
    """One axis of the filterpy constant-acceleration model.

    Parameters
    ----------
    dt : time step (s)
    process_var : ``var`` of ``Q_discrete_white_noise`` ((m/s²)² per step)

    Returns
    -------
    F : (3, 3) transition of ``[p, v, a]``
    Q : (3, 3) process noise, the diagonal block of ``Q_discrete_white_noise(3, dt, var, block_size=3)``
    """
    F = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    Q = Q_discrete_white_noise(dim=3, dt=dt, var=process_var, block_size=3)[:3, :3]
    return F, np.ascontiguousarray(Q)


def make_filterpy_filter(
    position: np.ndarray, dt: float, process_var: float, meas_std: float, init_std: tuple[float, float, float]
) -> KalmanFilter:
    """The per-marker filterpy ``KalmanFilter(dim_x=9, dim_z=3)`` the bank is equivalent to."""
    F1, _ = kalman_model(dt, process_var)
    kf = KalmanFilter(dim_x=9, dim_z=3)
    kf.F = np.kron(np.eye(3), F1)  # three identical axis blocks
    kf.Q = Q_discrete_white_noise(dim=3, dt=dt, var=process_var, block_size=3)
    kf.H = np.zeros((3, 9))
    kf.H[0, 0] = kf.H[1, 3] = kf.H[2, 6] = 1.0
    kf.R = np.eye(3) * meas_std**2
    kf.P = np.diag(np.tile(np.square(init_std), 3))
    x = np.zeros(9)
    x[[0, 3, 6]] = position
    kf.x = x.reshape(9, 1)
    return kf


class MarkerKalmanBank:
    """filterpy-equivalent constant-acceleration filters of all M markers of a body.

    Attributes
    ----------
    x : (M, 3, 3) states ``[marker, axis, (p, v, a)]`` (m, m/s, m/s²)
    P : (3, 3) the common per-axis covariance block
    """

    def __init__(
        self, dt: float, process_var: float, meas_std: float, init_std: tuple[float, float, float], n_markers: int
    ) -> None:
        self.F, self.Q = kalman_model(dt, process_var)
        self.r2 = float(meas_std) ** 2
        self.P0 = np.diag(np.square(np.asarray(init_std, float)))
        self.x = np.zeros((n_markers, 3, 3))
        self.P = self.P0.copy()
        self.initialised = False

    def reset(self) -> None:
        """Forget the state (the next :meth:`update` re-initialises)."""
        self.initialised = False

    def predict(self) -> None:
        """``x = F x``; ``P = F P Fᵀ + Q`` (filterpy ``predict``)."""
        if not self.initialised:
            return
        self.x = self.x @ self.F.T  # x = F x (per marker and axis)
        self.P = self.F @ self.P @ self.F.T + self.Q  # P = FPFᵀ + Q

    @property
    def positions(self) -> np.ndarray:
        """(M, 3) predicted / filtered marker positions (m)."""
        return self.x[:, :, 0].copy()

    def update(self, z: np.ndarray) -> None:
        """Measurement update with (M, 3) marker positions (filterpy ``update``, Joseph form).

        The first call initialises ``x = (z, 0, 0)``, ``P = P₀``.
        """
        z = np.asarray(z, float)
        if not self.initialised:
            self.x = np.zeros_like(self.x)
            self.x[:, :, 0] = z
            self.P = self.P0.copy()
            self.initialised = True
            return
        y = z - self.x[:, :, 0]  # y = z − Hx
        PHT = self.P[:, 0]  # P Hᵀ
        s = PHT[0] + self.r2  # S = H P Hᵀ + R
        K = PHT / s  # K = P Hᵀ S⁻¹
        self.x = self.x + y[:, :, None] * K  # x = x + K y
        I_KH = np.eye(3)
        I_KH[:, 0] -= K  # I − K H
        self.P = I_KH @ self.P @ I_KH.T + self.r2 * np.outer(K, K)  # P = (I−KH)P(I−KH)ᵀ + KRKᵀ
