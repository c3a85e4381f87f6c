"""Tests of factors/: point-on-plane factors, robust kernels, stacked factor, WNOA-interpolated factors."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import V, X

from graphmocap.factors import (
    KERNELS,
    MultiPoseStackedPlaneFactor,
    PointOnPlaneFactor,
    StackedPlaneFactor,
    plane_residuals,
    plane_weights,
    plane_whitened_residuals,
    robust_noise_model,
)
from graphmocap.factors.interp import InterpolatedPlaneFactor
from graphmocap.factors.kernels import DEFAULT_KERNEL_PARAMS, gtsam_mestimator, kernel_functions

KEY = X(0)

# ----------------------------------------------------------------------------------------------------
# helpers


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _values(pose: gtsam.Pose3, key: int = KEY) -> gtsam.Values:
    v = gtsam.Values()
    v.insert(key, pose)
    return v


def _planes(rng: np.random.Generator, pose: gtsam.Pose3, n_planes: int, n_markers: int = 8, outliers: int = 0):
    """Planes through noisy marker positions of a ~10 cm body; ``outliers`` planes moved 3–6 cm (wrong IDs)."""
    markers = rng.normal(size=(n_markers, 3)) * 0.06
    pts = markers[rng.integers(0, n_markers, n_planes)]
    normals = _unit(rng.normal(size=(n_planes, 3)))
    sigmas = rng.uniform(1e-3, 2e-3, n_planes)
    offsets = plane_residuals(pose, normals, np.zeros(n_planes), pts) + sigmas * rng.normal(size=n_planes)
    if outliers:
        offsets[:outliers] += rng.choice([-1.0, 1.0], outliers) * rng.uniform(0.03, 0.06, outliers)
    return normals, offsets, pts, sigmas


def _numerical_jacobian(fun, pose: gtsam.Pose3, h: float = 1e-6) -> np.ndarray:
    """Central differences on the manifold: columns (f(T·Exp(h e_i)) − f(T·Exp(−h e_i))) / 2h."""
    cols = []
    for i in range(6):
        e = np.zeros(6)
        e[i] = h
        cols.append((fun(pose.retract(e)) - fun(pose.retract(-e))) / (2 * h))
    return np.stack(cols, axis=-1)


def _jacobian(factor: gtsam.NonlinearFactor, values: gtsam.Values, keys: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Whitened (A, b) of a factor's linearisation, columns in the order of ``keys``."""
    g = gtsam.GaussianFactorGraph()
    g.add(factor.linearize(values))
    order = gtsam.Ordering()
    for k in keys:
        order.push_back(k)
    return g.jacobian(order)


def _rel_close(a: np.ndarray, b: np.ndarray, rel: float) -> bool:
    return float(np.max(np.abs(a - b))) <= rel * max(float(np.max(np.abs(b))), 1e-300)


# poses at which the Jacobians are checked: generic and near-degenerate ones
POSES = {
    "generic": gtsam.Pose3(gtsam.Rot3.Expmap(np.array([0.4, -0.7, 1.1])), np.array([0.8, -1.2, 1.5])),
    "identity": gtsam.Pose3(),
    "near_pi": gtsam.Pose3(
        gtsam.Rot3.Expmap(_unit(np.array([1.0, 2.0, -0.5])) * (np.pi - 1e-7)), np.array([0.3, 0.1, 2.0])
    ),
    "exact_pi": gtsam.Pose3(gtsam.Rot3.Expmap(np.array([0.0, 0.0, np.pi])), np.array([-1.0, 0.5, 0.2])),
}


def _degenerate_planes(case: str, pose: gtsam.Pose3, rng: np.random.Generator):
    """Planes for a pose case plus the two geometric degeneracies: X = 0 and n ∥ t."""
    n, d, pts, s = _planes(rng, pose, 12)
    pts[0] = 0.0  # marker at the body origin
    pts[1] = 0.0
    t = pose.translation()
    if np.linalg.norm(t) > 0:
        n[2] = t / np.linalg.norm(t)  # normal parallel to the translation
        n[3] = -t / np.linalg.norm(t)
    d[:4] = plane_residuals(pose, n[:4], np.zeros(4), pts[:4]) + 1e-3
    return n, d, pts, s


# ----------------------------------------------------------------------------------------------------
# kernels


@pytest.mark.crossimpl
@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("k", [0.5, 1.0, None, 3.0, 10.0])
def test_kernels_equal_gtsam_mestimators(kernel: str, k: float | None) -> None:
    u = np.concatenate([np.linspace(-30, 30, 1201), [0.0, 1e-300, -1e-12, 1.345, 2.3849, 4.6851, 10.0, -10.0]])
    rho, w = kernel_functions(kernel, k)(u)
    me = gtsam_mestimator(kernel, k)
    if me is None:
        rho_g, w_g = 0.5 * u * u, np.ones_like(u)
    else:
        rho_g = np.array([me.loss(x) for x in u])
        w_g = np.array([me.weight(x) for x in u])
    np.testing.assert_allclose(rho, rho_g, rtol=1e-13, atol=1e-300)
    np.testing.assert_allclose(w, w_g, rtol=1e-13, atol=1e-15)
    assert np.all((w >= 0) & (w <= 1))


def test_kernel_validation() -> None:
    with pytest.raises(ValueError, match="unknown robust kernel"):
        kernel_functions("welsch", 1.0)
    for bad in (0.0, -1.0, np.inf, np.nan):
        with pytest.raises(ValueError, match="kernel_param"):
            kernel_functions("huber", bad)
    assert kernel_functions("HUBER", None)(np.array([2.0]))[1][0] == pytest.approx(1.345 / 2.0)


# ----------------------------------------------------------------------------------------------------
# single-plane reference factor


@pytest.mark.parametrize("case", sorted(POSES))
def test_point_on_plane_value_and_numerical_jacobian(case: str) -> None:
    pose = POSES[case]
    rng = np.random.default_rng(1)
    n, d, pts, s = _degenerate_planes(case, pose, rng)
    for i in range(n.shape[0]):
        f = PointOnPlaneFactor(KEY, n[i], d[i], pts[i], gtsam.noiseModel.Isotropic.Sigma(1, s[i]))
        A, b = _jacobian(f, _values(pose), [KEY])
        e = float(n[i] @ (pose.rotation().matrix() @ pts[i] + pose.translation()) - d[i])
        np.testing.assert_allclose(-b * s[i], [e], rtol=1e-12, atol=1e-15)
        assert f.error(_values(pose)) == pytest.approx(0.5 * (e / s[i]) ** 2, rel=1e-12)
        Jn = _numerical_jacobian(lambda T, i=i: plane_residuals(T, n[i : i + 1], d[i : i + 1], pts[i : i + 1]), pose)
        np.testing.assert_allclose(A * s[i], Jn, rtol=0, atol=1e-8)


@pytest.mark.crossimpl
@pytest.mark.parametrize("case", sorted(POSES))
def test_point_on_plane_equals_gtsam_geometry(case: str) -> None:
    """Cross-check against GTSAM's own geometry: Pose3.transformFrom (with its Jacobian) and OrientedPlane3.

    No built-in GTSAM factor computes n·(T·X) − d, so the check uses the built-in pieces it is made of:
    ``e = nᵀ transformFrom(X)`` with ``de/dξ = nᵀ H_self``, and the world plane moved into the body frame
    by ``OrientedPlane3.transform`` (GTSAM planes are ``n·x + c = 0``), ``e = n_b·X + c_b`` with
    ``de/dξ = Xᵀ B(n_b) H[0:2] + H[2]`` (B the Unit3 basis).
    """
    pose = POSES[case]
    rng = np.random.default_rng(2)
    n, d, pts, _ = _degenerate_planes(case, pose, rng)
    for i in range(n.shape[0]):
        f = PointOnPlaneFactor(KEY, n[i], d[i], pts[i], gtsam.noiseModel.Unit.Create(1))
        A, b = _jacobian(f, _values(pose), [KEY])
        # Pose3.transformFrom
        H = np.zeros((3, 6), order="F")
        p = pose.transformFrom(pts[i], H)
        np.testing.assert_allclose(-b, [n[i] @ p - d[i]], rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(A[0], n[i] @ H, rtol=1e-12, atol=1e-14)
        # OrientedPlane3
        Hr = np.zeros((3, 6), order="F")
        body_plane = gtsam.OrientedPlane3(gtsam.Unit3(n[i]), -d[i]).transform(pose, None, Hr)
        coef = body_plane.planeCoefficients()
        np.testing.assert_allclose(-b, [coef[:3] @ pts[i] + coef[3]], rtol=1e-11, atol=1e-13)
        J_plane = pts[i] @ body_plane.normal().basis() @ Hr[:2] + Hr[2]
        np.testing.assert_allclose(A[0], J_plane, rtol=1e-10, atol=1e-12)


def test_point_on_plane_validation() -> None:
    nm = gtsam.noiseModel.Isotropic.Sigma(1, 1e-3)
    with pytest.raises(ValueError, match="unit"):
        PointOnPlaneFactor(KEY, [0.0, 0.0, 2.0], 1.0, [0.0, 0.0, 0.0], nm)
    with pytest.raises(ValueError, match="dimension 1"):
        PointOnPlaneFactor(KEY, [0.0, 0.0, 1.0], 1.0, [0.0, 0.0, 0.0], gtsam.noiseModel.Unit.Create(2))
    with pytest.raises(ValueError, match="exactly one plane"):
        PointOnPlaneFactor(KEY, np.eye(3)[:2], [1.0, 2.0], np.zeros((2, 3)), nm)


# ----------------------------------------------------------------------------------------------------
# stacked factor


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("case", sorted(POSES))
def test_stacked_value_and_numerical_jacobian(kernel: str, case: str) -> None:
    """error = Σρ(u) (ρ from GTSAM's mEstimator); linearisation b = −sqrt(w)u, A = sqrt(w)/σ · de/dξ (numerical)."""
    pose = POSES[case]
    rng = np.random.default_rng(3)
    n, d, pts, s = _degenerate_planes(case, pose, rng)
    d[4:7] += np.array([0.02, -0.05, 0.009])  # residuals beyond every threshold: Tukey weight 0 included
    k = 2.0
    f = StackedPlaneFactor(KEY, n, d, pts, s, kernel, k)
    vals = _values(pose)
    u = plane_residuals(pose, n, d, pts) / s
    me = gtsam_mestimator(kernel, k)
    rho = 0.5 * u * u if me is None else np.array([me.loss(x) for x in u])
    w = np.ones_like(u) if me is None else np.array([me.weight(x) for x in u])
    if kernel == "tukey":
        assert (w == 0).sum() >= 2
    assert f.error(vals) == pytest.approx(rho.sum(), rel=1e-12)
    A, b = _jacobian(f, vals, [KEY])
    np.testing.assert_allclose(-b, np.sqrt(w) * u, rtol=1e-10, atol=1e-10)
    Jn = _numerical_jacobian(lambda T: plane_residuals(T, n, d, pts), pose)
    scale = np.sqrt(w) / s
    np.testing.assert_allclose(A, scale[:, None] * Jn, rtol=0, atol=1e-8 * scale.max())


@pytest.mark.parametrize("kernel", KERNELS)
def test_stacked_equals_per_plane_error_and_hessian(kernel: str) -> None:
    """One stacked factor == N PointOnPlaneFactor with noiseModel.Robust: error and linearised Hessian."""
    rng = np.random.default_rng(4)
    truth = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(size=3)), rng.normal(size=3))
    n, d, pts, s = _planes(rng, truth, 60, outliers=6)
    k = DEFAULT_KERNEL_PARAMS[kernel]
    stacked = gtsam.NonlinearFactorGraph()
    stacked.add(StackedPlaneFactor(KEY, n, d, pts, s, kernel, k))
    per_plane = gtsam.NonlinearFactorGraph()
    for i in range(n.shape[0]):
        per_plane.add(PointOnPlaneFactor(KEY, n[i], d[i], pts[i], robust_noise_model(s[i], kernel, k)))
    for xi in (np.zeros(6), np.r_[0.01, -0.02, 0.01, 0.002, 0.003, -0.001], np.r_[0.3, 0.1, -0.2, 0.05, -0.04, 0.03]):
        vals = _values(truth.retract(xi))
        assert stacked.error(vals) == pytest.approx(per_plane.error(vals), rel=1e-12)
        H_s, g_s = stacked.linearize(vals).hessian()
        H_p, g_p = per_plane.linearize(vals).hessian()
        assert _rel_close(H_s, H_p, 1e-9)
        assert _rel_close(g_s, g_p, 1e-9)


def _lm_params() -> gtsam.LevenbergMarquardtParams:
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(100)
    params.setRelativeErrorTol(1e-14)
    params.setAbsoluteErrorTol(1e-14)
    return params


# kernel thresholds (units of σ) per start: from 20° / 5 cm away every residual is tens of σ, where
# Tukey's weight is exactly 0 and Geman–McClure's ~1e-6, so the far start uses wide thresholds
FAR_K = {"none": 1.0, "huber": 1.345, "cauchy": 2.3849, "tukey": 100.0, "geman_mcclure": 30.0}


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("start", ["near", "far"])
def test_stacked_equals_per_plane_lm_estimate(kernel: str, start: str) -> None:
    """LM on one stacked factor == LM on N robust per-plane factors, from 1°/2 mm and from 20°/5 cm.

    Every LM iterate agrees to 1e-12 while the cost still decreases by more than 1e-9 relative. Below
    that, LM's accept/reject decisions run on cost differences at the cost's rounding noise (≈1e-12
    relative here: u = (n·p − d)/σ cancels terms of |d|/σ ~ 1e3), which leaves the converged estimates
    ~1e-9 apart; they are compared in units of the estimate's own standard deviation: δᵀΛδ ≤ 1e-10
    (δ their difference, Λ the Hessian), i.e. equal to 1e-5 σ.
    """
    rng = np.random.default_rng(5)
    truth = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(size=3)), rng.normal(size=3))
    n, d, pts, s = _planes(rng, truth, 48, outliers=4)
    if start == "near":
        k = DEFAULT_KERNEL_PARAMS[kernel]
        xi = np.r_[_unit(rng.normal(size=3)) * np.deg2rad(1.0), _unit(rng.normal(size=3)) * 0.002]
    else:
        k = FAR_K[kernel]
        xi = np.r_[_unit(rng.normal(size=3)) * np.deg2rad(20.0), _unit(rng.normal(size=3)) * 0.05]
    x0 = truth.retract(xi)
    g_stacked = gtsam.NonlinearFactorGraph()
    g_stacked.add(StackedPlaneFactor(KEY, n, d, pts, s, kernel, k))
    g_per = gtsam.NonlinearFactorGraph()
    for i in range(n.shape[0]):
        g_per.add(PointOnPlaneFactor(KEY, n[i], d[i], pts[i], robust_noise_model(s[i], kernel, k)))

    # lock-step iterates
    o_s = gtsam.LevenbergMarquardtOptimizer(g_stacked, _values(x0), _lm_params())
    o_p = gtsam.LevenbergMarquardtOptimizer(g_per, _values(x0), _lm_params())
    steps = 0
    for _ in range(100):
        e_before = o_s.error()
        o_s.iterate()
        o_p.iterate()
        if e_before - o_s.error() <= 1e-9 * e_before:
            break
        steps += 1
        dev = o_s.values().atPose3(KEY).localCoordinates(o_p.values().atPose3(KEY))
        np.testing.assert_allclose(dev, 0.0, atol=1e-12)
        assert o_s.error() == pytest.approx(o_p.error(), rel=1e-12)
    assert steps >= 3

    # converged estimates
    est_s = gtsam.LevenbergMarquardtOptimizer(g_stacked, _values(x0), _lm_params()).optimize().atPose3(KEY)
    est_p = gtsam.LevenbergMarquardtOptimizer(g_per, _values(x0), _lm_params()).optimize().atPose3(KEY)
    delta = est_s.localCoordinates(est_p)
    Lam, _ = g_stacked.linearize(_values(est_s)).hessian()
    cost = g_stacked.error(_values(est_s))
    assert delta @ Lam @ delta <= 1e-10
    # the optimisation did real work: it moved most of the way and reached a minimum at least as low as the truth's
    assert np.linalg.norm(x0.localCoordinates(est_s)) > 0.5 * np.linalg.norm(xi)
    assert cost <= g_stacked.error(_values(truth)) * (1 + 1e-9)
    if kernel != "none" and (start == "near" or kernel in ("huber", "cauchy")):
        # robust estimate consistent with the truth despite the wrong IDs: Mahalanobis² < 30 (χ²₆ tail 4e-5)
        dev = est_s.localCoordinates(truth)
        assert dev @ Lam @ dev < 30.0


def test_plane_weights_and_residuals() -> None:
    rng = np.random.default_rng(6)
    truth = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(size=3)), rng.normal(size=3))
    n, d, pts, s = _planes(rng, truth, 30, outliers=3)
    e = plane_residuals(truth, n, d, pts)
    R, t = truth.rotation().matrix(), truth.translation()
    np.testing.assert_allclose(e, [n[i] @ (R @ pts[i] + t) - d[i] for i in range(30)], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(plane_residuals(truth.matrix(), n, d, pts), e, rtol=0, atol=0)
    np.testing.assert_allclose(plane_whitened_residuals(truth, n, d, pts, s), e / s, rtol=1e-15)
    for kernel in KERNELS:
        k = 3.0
        w = plane_weights(truth, n, d, pts, s, kernel, k)
        me = gtsam_mestimator(kernel, k)
        w_g = np.ones(30) if me is None else np.array([me.weight(x) for x in e / s])
        np.testing.assert_allclose(w, w_g, rtol=1e-13)
        if kernel != "none":  # the wrong-ID planes (3–6 cm at σ ≤ 2 mm) are the lowest-weighted ones
            assert w[:3].max() < 0.2 and w[:3].max() <= w[3:].min()
    assert plane_weights(truth, n, d, pts, 1e-3, "huber", 1.0).shape == (30,)  # scalar sigma broadcasts


def test_stacked_validation() -> None:
    n = np.eye(3)
    with pytest.raises(ValueError, match="at least one plane"):
        StackedPlaneFactor(KEY, np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)), np.zeros(0))
    with pytest.raises(ValueError, match="disagree"):
        StackedPlaneFactor(KEY, n, np.zeros(2), np.zeros((3, 3)), np.ones(3))
    with pytest.raises(ValueError, match="unit"):
        StackedPlaneFactor(KEY, 2 * n, np.zeros(3), np.zeros((3, 3)), np.ones(3))
    with pytest.raises(ValueError, match="sigmas"):
        StackedPlaneFactor(KEY, n, np.zeros(3), np.zeros((3, 3)), np.array([1.0, 0.0, 1.0]))
    with pytest.raises(ValueError, match="non-finite"):
        StackedPlaneFactor(KEY, n, np.array([0.0, np.nan, 0.0]), np.zeros((3, 3)), np.ones(3))
    with pytest.raises(ValueError, match="unknown robust kernel"):
        StackedPlaneFactor(KEY, n, np.zeros(3), np.zeros((3, 3)), np.ones(3), "l1")
    with pytest.raises(ValueError, match="distinct"):
        MultiPoseStackedPlaneFactor([X(0), X(0)], [0, 1, 1], n, np.zeros(3), np.zeros((3, 3)), np.ones(3))
    with pytest.raises(ValueError, match="at least one plane"):
        MultiPoseStackedPlaneFactor([X(0), X(1)], [0, 0, 0], n, np.zeros(3), np.zeros((3, 3)), np.ones(3))
    with pytest.raises(ValueError, match="out of range"):
        MultiPoseStackedPlaneFactor([X(0), X(1)], [0, 1, 2], n, np.zeros(3), np.zeros((3, 3)), np.ones(3))


@pytest.mark.parametrize("kernel", ["none", "huber", "tukey"])
def test_multi_pose_stacked_equals_single_pose_factors(kernel: str) -> None:
    rng = np.random.default_rng(8)
    poses = [gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(size=3)), rng.normal(size=3)) for _ in range(3)]
    idx = rng.integers(0, 3, 40)
    idx[:3] = [0, 1, 2]
    n = _unit(rng.normal(size=(40, 3)))
    pts = rng.normal(size=(40, 3)) * 0.06
    s = rng.uniform(1e-3, 2e-3, 40)
    d = np.empty(40)
    for j in range(3):
        m = idx == j
        d[m] = plane_residuals(poses[j], n[m], np.zeros(m.sum()), pts[m]) + 3e-3 * rng.normal(size=m.sum())
    keys = [X(10), X(11), X(12)]
    multi = gtsam.NonlinearFactorGraph()
    multi.add(MultiPoseStackedPlaneFactor(keys, idx, n, d, pts, s, kernel, 1.5))
    single = gtsam.NonlinearFactorGraph()
    vals = gtsam.Values()
    for j in range(3):
        m = idx == j
        single.add(StackedPlaneFactor(keys[j], n[m], d[m], pts[m], s[m], kernel, 1.5))
        vals.insert(keys[j], poses[j].retract(rng.normal(size=6) * 1e-3))
    assert multi.error(vals) == pytest.approx(single.error(vals), rel=1e-12)
    order = gtsam.Ordering()
    for k in keys:
        order.push_back(k)
    H_m, g_m = multi.linearize(vals).hessian(order)
    H_s, g_s = single.linearize(vals).hessian(order)
    assert _rel_close(H_m, H_s, 1e-12) and _rel_close(g_m, g_s, 1e-12)


# ----------------------------------------------------------------------------------------------------
# WNOA interpolation (gtsam.WnoaInterpFactorPose3 around the stacked factor)

Q_PSD = np.array([50.0, 50.0, 50.0, 5.0, 5.0, 5.0])
DT = 1.0 / 240.0


def _two_states(rng: np.random.Generator):
    """Two bordering states (T, ϖ) one frame apart with a non-constant twist."""
    T0 = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(size=3)), rng.normal(size=3))
    w0 = np.r_[rng.normal(size=3) * 2.0, rng.normal(size=3) * 0.5]  # [ω rad/s, v m/s], body frame
    w1 = w0 + np.r_[rng.normal(size=3) * 0.5, rng.normal(size=3) * 0.1]
    T1 = T0.compose(gtsam.Pose3.Expmap(DT * (w0 + w1) / 2 + rng.normal(size=6) * 1e-4))
    sa, sb = gtsam.StateData(X(0), V(0), 0.0), gtsam.StateData(X(1), V(1), DT)
    vals = gtsam.Values()
    vals.insert(X(0), T0)
    vals.insert(X(1), T1)
    vals.insert(V(0), w0)
    vals.insert(V(1), w1)
    return sa, sb, vals


def _interp_poses(vals: gtsam.Values, sa, sb, slot_times: np.ndarray) -> list[gtsam.Pose3]:
    """GTSAM's own WNOA interpolation (updateInterpValuesPose3) at the given times."""
    states = [gtsam.StateData(gtsam.symbol("p", j), gtsam.symbol("q", j), float(t)) for j, t in enumerate(slot_times)]
    out = gtsam.updateInterpValuesPose3(gtsam.NonlinearFactorGraph(), vals, {sa, sb}, set(states), Q_PSD)
    return [out.atPose3(st.pose) for st in states]


@pytest.mark.parametrize("kernel", ["none", "cauchy", "tukey"])
def test_interpolated_factor_error_and_linearisation(kernel: str) -> None:
    """Wrapped stacked factor: error = Σρ(u) at GTSAM-interpolated poses; b = −sqrt(w)u; A = inner J · interp J."""
    rng = np.random.default_rng(9)
    sa, sb, vals = _two_states(rng)
    slots = np.array([0.0, 0.25, 0.5, 0.75]) * DT
    times = np.repeat(slots, 8)
    N = times.size
    poses = [vals.atPose3(X(0))] + _interp_poses(vals, sa, sb, slots[1:])
    pts = rng.normal(size=(N, 3)) * 0.06
    n = _unit(rng.normal(size=(N, 3)))
    s = rng.uniform(1e-3, 2e-3, N)
    slot = np.repeat(np.arange(4), 8)
    d = np.array([plane_residuals(poses[slot[i]], n[i : i + 1], [0.0], pts[i : i + 1])[0] for i in range(N)])
    d += s * rng.normal(size=N) * 2
    d[::9] += 0.02  # a few wrong IDs
    k = 2.0
    f = InterpolatedPlaneFactor(sa, sb, times, n, d, pts, s, kernel, k, Q_PSD)
    assert isinstance(f, gtsam.WnoaInterpFactorPose3)
    assert set(f.keys()) == {X(0), V(0), X(1), V(1)}

    u = np.array([plane_residuals(poses[slot[i]], n[i : i + 1], d[i : i + 1], pts[i : i + 1])[0] for i in range(N)]) / s
    rho, w = kernel_functions(kernel, k)(u)
    assert f.error(vals) == pytest.approx(rho.sum(), rel=1e-10)
    keys = [X(0), V(0), X(1), V(1)]
    A, b = _jacobian(f, vals, keys)
    np.testing.assert_allclose(-b, np.sqrt(w) * u, rtol=1e-9, atol=1e-9)

    # expected A: planes at t_a straight on X(0); interpolated ones through GTSAM's interpolation Jacobian,
    # read off a wrapped unit-noise pose prior at its own mean (its Jacobian is then the interpolation's)
    A_exp = np.zeros((N, 24))
    for j, t_j in enumerate(slots):
        m = slot == j
        J_inner = _numerical_jacobian(lambda T, m=m: plane_residuals(T, n[m], d[m], pts[m]), poses[j])
        J_inner *= (np.sqrt(w[m]) / s[m])[:, None]
        if j == 0:
            A_exp[m, 0:6] = J_inner
            continue
        st = gtsam.StateData(gtsam.symbol("p", 0), gtsam.symbol("q", 0), float(t_j))
        prior = gtsam.PriorFactorPose3(st.pose, poses[j], gtsam.noiseModel.Unit.Create(6))
        J_interp, _ = _jacobian(gtsam.WnoaInterpFactorPose3(prior, {sa, sb}, {st}, Q_PSD, True), vals, keys)
        A_exp[m] = J_inner @ J_interp
    np.testing.assert_allclose(A, A_exp, rtol=0, atol=1e-8 * np.abs(A_exp).max())


def test_interpolated_factor_border_times_need_no_interpolation() -> None:
    rng = np.random.default_rng(10)
    sa, sb, vals = _two_states(rng)
    n = _unit(rng.normal(size=(6, 3)))
    pts = rng.normal(size=(6, 3)) * 0.06
    d = rng.normal(size=6)
    f_a = InterpolatedPlaneFactor(sa, sb, 0.0, n, d, pts, 1e-3, "huber", 1.345)  # q not needed
    assert isinstance(f_a, gtsam.CustomFactor) and f_a.keys() == [X(0)]
    assert f_a.error(vals) == pytest.approx(StackedPlaneFactor(X(0), n, d, pts, 1e-3, "huber", 1.345).error(vals))
    f_ab = InterpolatedPlaneFactor(sa, sb, np.r_[np.zeros(3), np.full(3, DT)], n, d, pts, 1e-3)
    assert isinstance(f_ab, gtsam.CustomFactor) and set(f_ab.keys()) == {X(0), X(1)}
    with pytest.raises(ValueError, match="q_psd_diag"):
        InterpolatedPlaneFactor(sa, sb, 0.5 * DT, n, d, pts, 1e-3)
    with pytest.raises(ValueError, match="must lie in"):
        InterpolatedPlaneFactor(sa, sb, 1.5 * DT, n, d, pts, 1e-3, q_psd_diag=Q_PSD)
    with pytest.raises(ValueError, match="after"):
        InterpolatedPlaneFactor(sb, sa, 0.5 * DT, n, d, pts, 1e-3, q_psd_diag=Q_PSD)


def test_interpolated_smoother_recovers_strobed_trajectory() -> None:
    """Minimal smoother: 4 states, WNOA motion priors, strobed planes through interpolation; LM recovers the truth."""
    rng = np.random.default_rng(11)
    twist = np.array([1.5, -0.8, 0.6, 0.4, 0.2, -0.3])  # constant body twist: the WNOA mean motion
    T0 = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(size=3)), rng.normal(size=3))
    markers = rng.normal(size=(6, 3)) * 0.06
    n_frames, strobe = 4, DT / 6  # marker j lit at t_k + j·DT/6
    states = [gtsam.StateData(X(k), V(k), k * DT) for k in range(n_frames)]
    graph = gtsam.NonlinearFactorGraph()
    truth = gtsam.Values()
    for k in range(n_frames):
        truth.insert(X(k), T0.compose(gtsam.Pose3.Expmap(twist * k * DT)))
        truth.insert(V(k), twist)
    for k in range(n_frames - 1):
        graph.add(gtsam.WnoaMotionFactorPose3(states[k], states[k + 1], Q_PSD))
        mk = np.repeat(np.arange(6), 5)  # 5 planes per marker
        tau = mk * strobe
        pts = markers[mk]
        n = _unit(rng.normal(size=(mk.size, 3)))
        d = np.array(
            [
                plane_residuals(
                    T0.compose(gtsam.Pose3.Expmap(twist * (k * DT + tau[i]))), n[i : i + 1], [0.0], pts[i : i + 1]
                )[0]
                for i in range(mk.size)
            ]
        )
        d += 2e-5 * rng.normal(size=mk.size)
        graph.add(
            InterpolatedPlaneFactor(states[k], states[k + 1], k * DT + tau, n, d, pts, 2e-5, "huber", 1.345, Q_PSD)
        )
    # the last frame's own planes at its own time, so every state is observed
    n = _unit(rng.normal(size=(12, 3)))
    pts = markers[np.arange(12) % 6]
    d = plane_residuals(truth.atPose3(X(n_frames - 1)), n, np.zeros(12), pts) + 2e-5 * rng.normal(size=12)
    graph.add(StackedPlaneFactor(X(n_frames - 1), n, d, pts, 2e-5, "huber", 1.345))
    graph.add(gtsam.PriorFactorVector(V(0), twist, gtsam.noiseModel.Isotropic.Sigma(6, 10.0)))
    init = gtsam.Values()
    for k in range(n_frames):
        init.insert(X(k), truth.atPose3(X(k)).retract(np.r_[rng.normal(size=3) * 0.02, rng.normal(size=3) * 0.005]))
        init.insert(V(k), np.zeros(6))
    result = gtsam.LevenbergMarquardtOptimizer(graph, init).optimize()
    for k in range(n_frames):
        dev = truth.atPose3(X(k)).localCoordinates(result.atPose3(X(k)))
        assert np.linalg.norm(dev[:3]) < 1e-3 and np.linalg.norm(dev[3:]) < 1e-4, (k, dev)
    assert graph.error(result) < graph.error(init) * 1e-3
