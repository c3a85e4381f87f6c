"""The compiled WNOA information equals GTSAM's own linearisation of ``WnoaMotionFactorPose3``."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from graphmocap.engine.graph import V, X
from graphmocap.engine.wnoa_info import MAX_ANGLE, wnoa_information

Q_PSD = np.array([0.5, 0.5, 0.5, 0.05, 0.05, 0.05])


def _states(rng: np.random.Generator, spin_rad_s: float, speed_m_s: float, dt: float):
    """Two states ``dt`` apart: a random pose, a twist of the given magnitudes, velocities near it."""
    T0 = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(size=3)), rng.normal(size=3))
    axis = rng.normal(size=3)
    omega = spin_rad_s * axis / np.linalg.norm(axis)
    v = speed_m_s * rng.normal(size=3)
    T1 = T0.compose(gtsam.Pose3.Expmap(np.r_[omega, v] * dt))
    v0 = np.r_[omega, v] + 0.01 * rng.normal(size=6) * (spin_rad_s + speed_m_s > 0)
    v1 = np.r_[omega, v]
    return T0, v0, T1, v1


def _gtsam_information(T0, v0, T1, v1, dt) -> tuple[np.ndarray, np.ndarray]:
    """GTSAM's ``linearize(θ).information()`` in key order x0, v0, x1, v1, and the noise information."""
    f = gtsam.WnoaMotionFactorPose3(gtsam.StateData(X(0), V(0), 0.0), gtsam.StateData(X(1), V(1), dt), Q_PSD)
    theta = gtsam.Values()
    theta.insert(X(0), T0)
    theta.insert(V(0), v0)
    theta.insert(X(1), T1)
    theta.insert(V(1), v1)
    lin = f.linearize(theta)
    keys = list(lin.keys())
    idx = np.concatenate([np.arange(6) + 6 * keys.index(k) for k in (X(0), V(0), X(1), V(1))])
    return lin.information()[np.ix_(idx, idx)], f.noiseModel().information()


@pytest.mark.crossimpl
@pytest.mark.parametrize(
    ("spin", "speed"),
    [(0.0, 0.0), (1e-9, 0.0), (1e-4, 1.0), (0.1, 1.0), (3.0, 0.5), (20.0, 2.0), (300.0, 1.0)],
    ids=["at-rest", "tiny-spin", "slow", "generic", "fast", "faster", "wheel-spin"],
)
def test_wnoa_information_matches_gtsam_linearize(spin, speed):
    rng = np.random.default_rng(7)
    for dt in (1 / 300, 1 / 120):
        T0, v0, T1, v1 = _states(rng, spin, speed, dt)
        ref, W = _gtsam_information(T0, v0, T1, v1, dt)
        out = np.full((24, 24), 0.5)  # the kernel adds to what is there
        assert wnoa_information(T0.matrix(), v0, T1.matrix(), v1, dt, W, out)
        # relative to the largest entry (the information spans ~10 orders of magnitude)
        assert np.max(np.abs(out - 0.5 - ref)) <= 1e-10 * np.max(np.abs(ref))


def test_wnoa_information_leaves_large_rotations_to_gtsam():
    T0 = gtsam.Pose3()
    T1 = gtsam.Pose3(gtsam.Rot3.Expmap(np.array([0.0, 0.0, MAX_ANGLE + 0.05])), np.zeros(3))
    out = np.zeros((24, 24))
    assert not wnoa_information(T0.matrix(), np.zeros(6), T1.matrix(), np.zeros(6), 0.01, np.eye(12), out)
    assert not out.any()
