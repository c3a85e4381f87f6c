"""Real recorded motion: C3D reading, cluster fits, gaps and the recorded label swap."""

from __future__ import annotations

from pathlib import Path

import ezc3d
import numpy as np
import pytest

from graphmocap.core.geometry import quat_to_rotmat, so3_exp, so3_log
from graphmocap.io.c3d_motion import REAL_MOTION_ENV, load_cluster, read_c3d_points, resolve_real_motion_file
from graphmocap.io.scenario import simulate_scenario_file
from graphmocap.sim.recorded import fit_cluster, placement_transform, select_labels

REAL_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real-motion"
needs_data = pytest.mark.skipif(not REAL_DIR.exists(), reason=f"real-motion data absent ({REAL_DIR})")
SWAP = [{"frame": 1952, "a": "Foot_Marker3", "b": "Foot_Marker5"}]


@pytest.fixture(scope="module")
def walking():
    return read_c3d_points(REAL_DIR / "walkingOptiTrack.c3d")


def _pairwise(X: np.ndarray) -> np.ndarray:
    return np.linalg.norm(X[:, None] - X[None], axis=2)


# ---------------------------------------------------------------- without the shared data


def test_read_c3d_units_and_zero_gaps(tmp_path: Path) -> None:
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [50]
    c["parameters"]["POINT"]["LABELS"]["value"] = ("M1", "M10", "M2", "X")
    pts = np.ones((4, 4, 5))
    pts[:3] = np.arange(60, dtype=float).reshape(3, 4, 5) + 1.0
    pts[:3, 1, 2] = 0.0  # a writer storing a gap as zeros
    c["data"]["points"] = pts
    c.add_parameter("POINT", "UNITS", ["mm"])
    path = tmp_path / "t.c3d"
    c.write(str(path))
    d = read_c3d_points(path)
    assert d.rate_hz == 50 and d.labels == ["M1", "M10", "M2", "X"] and d.points.shape == (5, 4, 3)
    np.testing.assert_allclose(d.points[0, 0], pts[:3, 0, 0] / 1000.0)  # mm → m
    assert np.isnan(d.points[2, 1]).all()
    assert np.isfinite(np.delete(d.points.reshape(-1, 3), 2 * 4 + 1, axis=0)).all()
    assert select_labels(d.labels, "M*") == [0, 2, 1]  # natural order: M1, M2, M10
    assert select_labels(d.labels, ["X", "M1"]) == [3, 0]
    with pytest.raises(KeyError):
        select_labels(d.labels, "Q*")


def test_missing_file_says_where_it_looked(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(REAL_MOTION_ENV, str(tmp_path))
    with pytest.raises(FileNotFoundError, match=str(tmp_path)):
        resolve_real_motion_file("nothing.c3d")


def test_fit_cluster_recovers_a_synthetic_rigid_motion() -> None:
    rng = np.random.default_rng(0)
    body = rng.normal(size=(5, 3)) * 0.05
    F = 200
    R = so3_exp(np.cumsum(rng.normal(size=(F, 3)) * 0.05, axis=0))
    t = np.cumsum(rng.normal(size=(F, 3)) * 0.01, axis=0)
    P = np.einsum("fab,mb->fma", R, body) + t[:, None]
    P[rng.random((F, 5)) < 0.2] = np.nan
    P[50:60, 1:4] = np.nan  # frames with < 3 markers: interpolated
    fit = fit_cluster(P, rate_hz=100.0)
    assert fit.rms_m < 1e-12
    assert not fit.fitted[50:60].any() and fit.fitted.sum() > 150
    # pairwise distances of the recovered geometry match the true body
    np.testing.assert_allclose(_pairwise(fit.body_points), _pairwise(body), atol=1e-12)
    full = np.einsum("fab,mb->fma", R, body) + t[:, None]
    np.testing.assert_allclose(fit.predicted()[fit.fitted], full[fit.fitted], atol=1e-12)


# ---------------------------------------------------------------- on the real recordings


@needs_data
def test_box_is_rigid_to_a_millimetre() -> None:
    fit = load_cluster(REAL_DIR / "markers_analogs.c3d", "boite:*")
    assert len(fit.labels) == 8 and fit.n_frames == 580 and fit.rate_hz == 100
    assert fit.rms_m < 1e-3
    assert np.nanmax(fit.residuals()[fit.fitted]) < 5e-3


@needs_data
def test_walking_knee_cluster(walking) -> None:
    fit = load_cluster(walking.path, "Knee_Marker*", data=walking)
    assert fit.labels == [f"Knee_Marker{i}" for i in range(1, 5)]
    assert fit.n_frames == 3361 and fit.rate_hz == 160
    assert fit.rms_m < 2e-3
    # fitted poses reproduce every recorded marker of the fitted frames within a few mm
    assert np.nanmax(fit.residuals()[fit.fitted]) < 5e-3
    # gaps are the file's own: where the file has no sample, the fit says "not visible"
    np.testing.assert_array_equal(fit.visible, np.isfinite(walking.points[:, 5:9, 0]))
    assert (~fit.visible[:, 1]).sum() > 100  # Knee_Marker2 has many real gaps
    assert np.all(fit.fitted == (fit.visible.sum(axis=1) >= 3))


@needs_data
def test_walking_foot_label_swap(walking) -> None:
    raw = load_cluster(walking.path, "Foot_Marker*", data=walking)
    fixed = load_cluster(walking.path, "Foot_Marker*", data=walking, label_swaps=SWAP)
    assert raw.residual_rms_m[1952] > 0.02  # the recorded swap breaks the rigid fit in that frame
    assert fixed.residual_rms_m[1952] < 5e-3
    assert np.nanmax(fixed.residual_rms_m) < 1e-2  # the foot is the least rigid cluster, still < 1 cm
    j3, j5 = fixed.labels.index("Foot_Marker3"), fixed.labels.index("Foot_Marker5")
    np.testing.assert_array_equal(fixed.points[1952, j3], raw.points[1952, j5])


@needs_data
def test_walking_scenario_keeps_gaps_and_swap() -> None:
    take = simulate_scenario_file("scenarios/real_walking_knee.yaml")
    assert take.n_frames == 3361 and take.rate_hz == 160
    o = take.observations
    true_ids = o.marker.copy()
    true_ids[take.meta["wrong_id_rows"]] = take.meta["wrong_id_true_marker"]
    labels = take.meta["real_motion"]["marker_labels"]
    walk = read_c3d_points(REAL_DIR / "walkingOptiTrack.c3d")
    col = {lab: i for i, lab in enumerate(walk.labels)}
    recorded = np.isfinite(walk.points[:, :, 0])
    cols = np.array([col[labels[str(i)]] for i in true_ids])
    assert recorded[o.frame, cols].all()  # nothing is observed where the file has a gap
    # and the recorded samples are observed (the placed walk stays inside the rig's view)
    seen = np.zeros_like(recorded)
    seen[o.frame, cols] = True
    used = sorted(col[lab] for lab in labels.values())
    np.testing.assert_array_equal(seen[:, used], recorded[:, used])
    # the recorded label swap: frame 1952's Foot_Marker3 / Foot_Marker5 planes carry each other's IDs
    swap = np.array(take.meta["label_swap_rows"])
    assert len(swap) > 0 and np.all(o.frame[swap] == 1952)
    pairs = {(labels[str(a)], labels[str(b)]) for a, b in zip(true_ids[swap], o.marker[swap], strict=True)}
    assert pairs == {("Foot_Marker3", "Foot_Marker5"), ("Foot_Marker5", "Foot_Marker3")}
    # the truth is placed in front of the rig
    both = np.concatenate([take.truth["knee"][:, :3], take.truth["foot"][:, :3]])
    np.testing.assert_allclose(both.mean(axis=0), [0.0, 0.0, 1.0], atol=0.05)


@needs_data
def test_wheel_turns_full_turns() -> None:
    take = simulate_scenario_file("scenarios/real_wheel.yaml")
    R = quat_to_rotmat(take.truth["wheel"][:, 3:])
    step = np.linalg.norm(so3_log(np.einsum("fba,fbc->fac", R[:-1], R[1:])), axis=1)
    assert step.sum() > 4 * 2 * np.pi  # several full turns
    span = np.ptp(take.truth["wheel"][:, :3], axis=0)
    assert np.all(span < 1.0)  # the chair's travel is removed: the wheel stays in the volume


@needs_data
def test_wheel_full_recording_reacquires_with_three_markers() -> None:
    take = simulate_scenario_file("scenarios/real_wheel_full.yaml")
    assert take.n_frames == 3678 and len(take.rig.cameras) == 24  # the whole recording
    R = quat_to_rotmat(take.truth["wheel"][:, 3:])
    rate_deg = np.degrees(np.linalg.norm(so3_log(np.einsum("fba,fbc->fac", R[:-1], R[1:])), axis=1)) * take.rate_hz
    assert rate_deg.max() > 1000
    planes = np.array(take.meta["planes_per_frame"]["wheel"])
    markers = np.array(take.meta["markers_per_frame"]["wheel"])
    under = (planes < 6) | (markers < 3)
    after_gap = np.flatnonzero(under[:-1] & ~under[1:]) + 1
    assert len(after_gap) >= 20 and np.sum(markers[after_gap] == 3) >= 20  # the recording's real gaps


def test_placement_transform_up_axis() -> None:
    t = [np.array([[0.0, 1.0, 0.0], [0.0, 3.0, 0.0]])]
    A, s = placement_transform(t, [1.0, 2.0, 3.0], up_axis="y")
    np.testing.assert_allclose(A @ [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(np.mean(t[0] @ A.T + s, axis=0), [1.0, 2.0, 3.0], atol=1e-15)
    assert np.isclose(np.linalg.det(A), 1.0)
