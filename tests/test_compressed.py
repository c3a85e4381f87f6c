"""Compressed frame factor (factors/compressed.py): first-order equivalence with the stacked factor."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import X

from graphmocap.factors import StackedPlaneFactor, plane_residuals
from graphmocap.factors.compressed import (
    CompressedFrameFactor,
    frame_information,
    information_is_usable,
    robust_frame_optimum,
)
from graphmocap.factors.kernels import KERNELS, curvature, rho

KEY = X(0)
KERNEL_K = {"none": 1.0, "huber": 1.345, "cauchy": 3.0, "tukey": 4.6851, "geman_mcclure": 3.0}


def _frame(rng: np.random.Generator, n_planes: int = 60, outliers: int = 0, sigma: float = 1e-4):
    """A well-determined frame of a ~12 cm body at a random pose: planes with Gaussian noise (+ wrong IDs)."""
    pose = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(size=3)), rng.normal(size=3))
    markers = rng.normal(size=(6, 3)) * 0.06
    pts = markers[np.arange(n_planes) % 6]
    normals = rng.normal(size=(n_planes, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    sigmas = np.full(n_planes, sigma)
    offsets = plane_residuals(pose, normals, np.zeros(n_planes), pts) + sigma * rng.normal(size=n_planes)
    if outliers:
        offsets[:outliers] += rng.choice([-1.0, 1.0], outliers) * rng.uniform(30, 60, outliers) * sigma
    return pose, normals, offsets, pts, sigmas


def _values(pose: gtsam.Pose3) -> gtsam.Values:
    v = gtsam.Values()
    v.insert(KEY, pose)
    return v


def _num_gradient(factor, pose: gtsam.Pose3, h: float = 1e-7) -> np.ndarray:
    """Central differences of ``factor.error`` on the manifold (right perturbation)."""
    g = np.zeros(6)
    for i in range(6):
        e = np.zeros(6)
        e[i] = h
        g[i] = (factor.error(_values(pose.retract(e))) - factor.error(_values(pose.retract(-e)))) / (2 * h)
    return g


@pytest.mark.parametrize("kernel", KERNELS)
def test_curvature_is_second_derivative_of_rho(kernel):
    u = np.linspace(-12, 12, 97) + 0.013  # avoid Huber's/Tukey's kinks exactly at a sample
    h = 1e-4
    k = KERNEL_K[kernel]
    num = (rho(u + h, kernel, k) - 2 * rho(u, kernel, k) + rho(u - h, kernel, k)) / h**2
    kinks = np.abs(np.abs(u) - k) < 2 * h
    np.testing.assert_allclose(curvature(u, kernel, k)[~kinks], num[~kinks], atol=1e-5)


@pytest.mark.parametrize("kernel", ["none", "huber", "cauchy", "tukey", "geman_mcclure"])
def test_compressed_matches_stacked_to_first_order(kernel):
    rng = np.random.default_rng(7)
    pose_true, n, d, pts, s = _frame(rng, outliers=0 if kernel == "none" else 4)
    k = KERNEL_K[kernel]
    stacked = StackedPlaneFactor(KEY, n, d, pts, s, kernel, k)
    start = pose_true.compose(gtsam.Pose3.Expmap(rng.normal(size=6) * 1e-4))
    t_hat, _, converged = robust_frame_optimum(start, n, d, pts, s, kernel, k)
    assert converged
    # the optimum: the stacked factor's gradient vanishes there (relative to its curvature scale)
    H = frame_information(t_hat, n, d, pts, s, kernel, k)
    g0 = _num_gradient(stacked, t_hat)
    assert np.linalg.norm(np.linalg.solve(H, g0)) < 1e-8  # Newton step from T̂ below 10 nm / 10 nrad
    comp = CompressedFrameFactor(KEY, t_hat, H)
    e0 = stacked.error(_values(t_hat))
    assert comp.error(_values(t_hat)) == pytest.approx(0.0, abs=1e-20)
    direction = rng.normal(size=6)
    direction /= np.linalg.norm(direction)
    gaps_err, gaps_grad = [], []
    for scale in (4e-6, 2e-6, 1e-6):
        T = t_hat.retract(direction * scale)
        de_stacked = stacked.error(_values(T)) - e0
        de_comp = comp.error(_values(T))
        # error: equal to second order, the difference is O(|ξ|³) relative to the quadratic term
        gaps_err.append(abs(de_stacked - de_comp) / de_comp)
        gs, gc = _num_gradient(stacked, T, h=1e-8), _num_gradient(comp, T, h=1e-8)
        gaps_grad.append(np.linalg.norm(gs - gc) / np.linalg.norm(gc))
    # what is left is not the step (third order is invisible at these scales) but what H leaves out on
    # purpose: the Gauss–Newton term Σρ'(u)∇²u (~1e-6 relative) and, with outliers, the negative ρ″
    # clipped at 0 (measured 0.04 % cauchy, 0.5 % geman_mcclure)
    tol = 1e-4 if kernel in ("none", "huber") else 1e-2
    assert max(gaps_err) < tol and max(gaps_grad) < tol


def test_compressed_optimum_in_a_graph_matches_stacked():
    """A frame plus a second (prior) factor pulling elsewhere: both graphs settle at the same pose."""
    rng = np.random.default_rng(11)
    pose_true, n, d, pts, s = _frame(rng, outliers=3)
    kernel, k = "cauchy", 3.0
    t_hat, _, _ = robust_frame_optimum(pose_true, n, d, pts, s, kernel, k)
    H = frame_information(t_hat, n, d, pts, s, kernel, k)
    # a prior ~10 frame-sigmas away with comparable information (as the motion prior would be)
    pull = t_hat.retract(rng.normal(size=6) * 3e-6)
    prior = gtsam.PriorFactorPose3(KEY, pull, gtsam.noiseModel.Gaussian.Information(H))
    out = {}
    for name, f in (
        ("stacked", StackedPlaneFactor(KEY, n, d, pts, s, kernel, k)),
        ("comp", CompressedFrameFactor(KEY, t_hat, H)),
    ):
        g = gtsam.NonlinearFactorGraph()
        g.add(f)
        g.add(prior)
        params = gtsam.LevenbergMarquardtParams()
        params.setRelativeErrorTol(1e-14)
        params.setAbsoluteErrorTol(1e-16)
        out[name] = gtsam.LevenbergMarquardtOptimizer(g, _values(t_hat), params).optimize().atPose3(KEY)
    shift = np.linalg.norm(gtsam.Pose3.Logmap(t_hat.between(out["stacked"])))
    gap = np.linalg.norm(gtsam.Pose3.Logmap(out["comp"].between(out["stacked"])))
    assert shift > 1e-7  # the prior did move the optimum ...
    assert gap < 0.02 * shift  # ... and both factors moved it the same way (first-order equal)


def test_compressed_factor_numerical_jacobian():
    rng = np.random.default_rng(3)
    pose_true, n, d, pts, s = _frame(rng)
    H = frame_information(pose_true, n, d, pts, s, "cauchy", 3.0)
    f = CompressedFrameFactor(KEY, pose_true, H)
    T = pose_true.retract(rng.normal(size=6) * 1e-3)
    J = f.linearize(_values(T)).jacobian()[0]
    h = 1e-6
    num = np.stack(
        [
            (f.whitenedError(_values(T.retract(e))) - f.whitenedError(_values(T.retract(-e)))) / (2 * h)
            for e in np.eye(6) * h
        ],
        axis=1,
    )
    np.testing.assert_allclose(J, num, rtol=1e-5, atol=1e-6 * np.abs(num).max())


def test_singular_information_is_rejected():
    rng = np.random.default_rng(5)
    pose_true, n, d, pts, s = _frame(rng)
    one_marker = np.broadcast_to(pts[0], pts.shape)  # every plane through one point: rotation not fixed
    H = frame_information(pose_true, n, d, one_marker, s)
    assert not information_is_usable(H)
    with pytest.raises(ValueError, match="singular"):
        CompressedFrameFactor(KEY, pose_true, H)
    assert information_is_usable(frame_information(pose_true, n, d, pts, s))
