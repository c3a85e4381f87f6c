"""Linear-camera model: projection ↔ plane round trip, visibility limits, plane sigma."""

from __future__ import annotations

import numpy as np
import pytest

from graphmocap.core.geometry import so3_exp
from graphmocap.core.model import LinearCamera


def _random_camera(rng: np.random.Generator, cam_id: int = 0) -> LinearCamera:
    pixels = int(rng.integers(2048, 4097))
    return LinearCamera(
        id=cam_id,
        position=rng.uniform(-3.0, 3.0, size=3),
        rotation=so3_exp(rng.normal(size=3) * 2.0),
        focal_length_px=float(rng.uniform(1500.0, 4000.0)),
        principal_point_px=0.5 * pixels + float(rng.uniform(-20.0, 20.0)),
        pixels=pixels,
        noise_px=0.1,
        max_range_m=8.0,
    )


def _points_in_view(rng: np.random.Generator, cam: LinearCamera, n: int) -> np.ndarray:
    """World points at depth 0.5-6 m whose readings fall on the sensor (any height along the focal line)."""
    qz = rng.uniform(0.5, 6.0, n)
    u = rng.uniform(0.0, cam.pixels, n)
    q = np.stack([(u - cam.principal_point_px) / cam.focal_length_px * qz, rng.uniform(-2.0, 2.0, n), qz], axis=1)
    return q @ cam.rotation.T + cam.position  # p = R q + c


def test_projection_plane_round_trip_many_cameras() -> None:
    rng = np.random.default_rng(7)
    worst = 0.0
    for k in range(50):
        cam = _random_camera(rng, k)
        p = _points_in_view(rng, cam, 200)
        u, vis = cam.reading_of(p)
        assert vis.all()
        n, d = cam.plane_of(u)
        np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-14)
        worst = max(worst, float(np.max(np.abs(np.sum(n * p, axis=1) - d))))
        # every plane contains the focal line: the optical centre and the line direction
        np.testing.assert_allclose(n @ cam.position, d, atol=1e-12)
        np.testing.assert_allclose(n @ cam.focal_line_direction, 0.0, atol=1e-14)
    assert worst < 1e-12


def test_reading_is_the_projection_formula() -> None:
    rng = np.random.default_rng(8)
    cam = _random_camera(rng)
    p = _points_in_view(rng, cam, 100)
    q = (p - cam.position) @ cam.rotation
    u, _ = cam.reading_of(p)
    np.testing.assert_allclose(u, cam.focal_length_px * q[:, 0] / q[:, 2] + cam.principal_point_px, rtol=1e-13)


def _axis_camera(max_range: float = 5.0) -> LinearCamera:
    # at the origin, looking along world +z, measuring along world +x
    return LinearCamera(0, np.zeros(3), np.eye(3), 1000.0, 1000.0, 2000, 0.1, max_range)


def test_visibility_behind_camera() -> None:
    cam = _axis_camera()
    u, vis = cam.reading_of(np.array([[0.0, 0.0, -1.0], [0.1, 0.3, -0.01], [0.0, 0.0, 0.0]]))
    assert not vis.any()
    assert np.isnan(u).all()


def test_visibility_pixel_range() -> None:
    cam = _axis_camera()
    # u = f x / z + u0 with f = u0 = 1000, pixels = 2000: visible iff -1 <= x/z < 1
    x = np.array([-1.0001, -0.9999, 0.0, 0.9999, 1.0, 1.0001])
    p = np.stack([x, np.full(6, 5.0), np.ones(6)], axis=1)  # y is along the focal line: never limits
    _, vis = cam.reading_of(p)
    np.testing.assert_array_equal(vis, [False, True, True, True, False, False])


def test_visibility_range_limit() -> None:
    cam = _axis_camera(max_range=5.0)
    _, vis = cam.reading_of(np.array([[0.0, 0.0, 4.999], [0.0, 0.0, 5.0], [0.0, 0.0, 5.001], [0.0, 0.0, 50.0]]))
    np.testing.assert_array_equal(vis, [True, True, False, False])


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_plane_sigma_vs_finite_perturbation(seed: int) -> None:
    """Shift the reading by δ px and measure how far the plane moves at the true point.

    To first order the distance is ``δ q_z / (f √(1 + a²))`` with ``a = (u − u0)/f`` (``σ_u q_z / f``
    on the optical axis), which is what ``plane_sigma`` computes.
    """
    rng = np.random.default_rng(seed)
    cam = _random_camera(rng)
    p = _points_in_view(rng, cam, 500)
    u, _ = cam.reading_of(p)
    delta = 1e-4  # px, small enough for the first order, large enough for rounding
    n1, d1 = cam.plane_of(u + delta)
    moved = np.abs(np.sum(n1 * p, axis=1) - d1)
    formula = cam.plane_sigma(p, noise_px=delta)
    # plane_sigma uses the exact first-order formula, so the two agree to the second-order term
    np.testing.assert_allclose(moved, formula, rtol=1e-5)
    # on the optical axis the formula is exact
    q0 = np.array([[0.0, 0.7, 3.0]])
    p0 = q0 @ cam.rotation.T + cam.position
    u0, _ = cam.reading_of(p0)
    n2, d2 = cam.plane_of(u0 + delta)
    np.testing.assert_allclose(abs(n2[0] @ p0[0] - d2[0]), cam.plane_sigma(p0, noise_px=delta)[0], rtol=1e-6)


def test_plane_sigma_scales_with_depth_and_noise() -> None:
    cam = _axis_camera(max_range=np.inf)
    p = np.array([[0.0, 0.0, 1.0], [0.3, 1.0, 2.0], [0.0, -1.0, 4.0]])
    a = p[:, 0] / p[:, 2]  # off-axis slope (u − u0)/f of the axis camera
    expected = 0.1 * p[:, 2] / (1000.0 * np.sqrt(1 + a * a))  # σ = σ_u q_z / (f √(1+a²))
    np.testing.assert_allclose(cam.plane_sigma(p), expected, rtol=1e-15)
    np.testing.assert_allclose(cam.plane_sigma(p, noise_px=0.2), 2 * cam.plane_sigma(p), rtol=1e-15)
