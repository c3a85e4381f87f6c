"""Projective sensors: the camera model, the DLT, robust Gauss–Newton with distortion, paired calibration + CLI."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from graphmocap.calib.dlt import DegenerateCalibration, dlt_projective
from graphmocap.calib.paired import PairedTrial, calibrate_paired, fit_sensor, triangulate
from graphmocap.cli.main import main as cli_main
from graphmocap.core.model import Rig
from graphmocap.core.projective import ProjectiveCamera, normalise_matrix
from graphmocap.core.readings import RigPlanes, planes_from_readings
from graphmocap.io.ndi import MISSING_VALUE, NdiFile, make_ndi_3d, write_ndi
from graphmocap.io.schema import read_rig, write_rig

REPO = Path(__file__).resolve().parents[1]
BAR = REPO / "configs" / "rigs" / "optotrak_bar.yaml"
DIST = {"center": 1024.0, "scale": 1024.0, "k1": 2e-3, "curve": -3e-3}


def _bar(distortion: dict | None = None) -> list[ProjectiveCamera]:
    rig, _ = read_rig(BAR)
    return [ProjectiveCamera.from_linear(c, distortion) for c in rig.cameras]


def _volume(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.uniform([-0.5, 2.0, 0.5], [0.5, 3.0, 1.5], (n, 3))  # the bar's volume (m)


def test_projective_twin_of_a_pixel_camera_gives_the_same_planes():
    rig, _ = read_rig(BAR)
    X = _volume(np.random.default_rng(0), 50)
    for cam in rig.cameras:
        pc = ProjectiveCamera.from_linear(cam)
        u, vis = cam.reading_of(X)
        u2, vis2 = pc.reading_of(X)
        np.testing.assert_allclose(u2, u, rtol=0, atol=1e-9)
        assert np.array_equal(vis, vis2)
        n, d = cam.plane_of(u)
        n2, d2 = pc.plane_of(u)
        np.testing.assert_allclose(n2, n, atol=1e-12)
        np.testing.assert_allclose(d2, d, atol=1e-12)
        np.testing.assert_allclose(pc.plane_sigma(X), cam.plane_sigma(X), rtol=1e-9)
        assert pc.nominal_plane_sigma(3.0) == pytest.approx(cam.noise_px / cam.focal_length_px * 3.0, rel=1e-12)


def test_distorted_planes_contain_the_point_when_evaluated_there():
    X = _volume(np.random.default_rng(1), 40)
    for pc in _bar(DIST):
        u, _ = pc.reading_of(X)
        n, d = pc.plane_of(u, X)
        assert np.max(np.abs(np.einsum("ij,ij->i", n, X) - d)) < 1e-12  # n·X = d at the point estimate
        n0, d0 = pc.plane_of(u)  # without the point: v = 0, off by the curve term
        assert np.max(np.abs(np.einsum("ij,ij->i", n0, X) - d0)) > 1e-5


def test_projective_rig_yaml_round_trip_and_planes_from_readings(tmp_path):
    cams = _bar(DIST)
    rig = Rig(tuple(cams))
    write_rig(rig, tmp_path / "rig.yaml")
    back, _ = read_rig(tmp_path / "rig.yaml")
    for a, b in zip(cams, back.cameras, strict=True):
        assert np.array_equal(a.matrix, b.matrix) and a.distortion == b.distortion and a.noise_px == b.noise_px
    u = np.array([900.0, 1000.0, 1100.0, 1200.0])
    cam = np.array([0, 1, 2, 1])
    n, d, s = planes_from_readings(back, cam, u)
    n2, d2, s2 = RigPlanes(back).planes(RigPlanes(back).index(cam), u)
    np.testing.assert_allclose(n2, n, atol=1e-15)
    np.testing.assert_allclose(d2, d, atol=1e-15)
    assert np.array_equal(s, s2)
    text = (tmp_path / "rig.yaml").read_text().replace("matrix:", "matrixx:", 1)
    (tmp_path / "bad.yaml").write_text(text)
    with pytest.raises(ValueError, match=r"bad\.yaml:\d+: camera 0: unknown key 'matrixx'"):
        read_rig(tmp_path / "bad.yaml", display="bad.yaml")


def test_dlt_recovers_a_noise_free_sensor_to_1e9():
    rng = np.random.default_rng(2)
    X = _volume(rng, 60)
    for pc in _bar():
        u, vis = pc.reading_of(X)
        P = dlt_projective(X[vis], u[vis])
        assert np.max(np.abs(P - normalise_matrix(pc.matrix, X))) < 1e-9
    # a random (non-metric) 2×4 matrix too
    P0 = normalise_matrix(rng.normal(size=(2, 4)), X)
    cam = ProjectiveCamera(7, P0)
    u = cam.ideal_reading(X)
    assert np.max(np.abs(dlt_projective(X, u) - P0)) < 1e-9


def test_dlt_degenerate_point_sets_are_reported():
    rng = np.random.default_rng(3)
    pc = _bar()[0]
    X = _volume(rng, 30)
    X[:, 2] = 1.0  # coplanar
    u, _ = pc.reading_of(X)
    with pytest.raises(DegenerateCalibration, match="coplanar"):
        dlt_projective(X, u)
    with pytest.raises(DegenerateCalibration, match="at least 7"):
        dlt_projective(X[:6], u[:6])


def test_gauss_newton_recovers_distortion_and_rejects_outliers():
    rng = np.random.default_rng(4)
    X = _volume(rng, 300)
    truth = _bar(DIST)[0]
    u, vis = truth.reading_of(X)
    X, u = X[vis], u[vis]
    fit = fit_sensor(0, X, u, distortion=("k1", "curve"), reference=DIST)
    assert fit.rms < 1e-9 and fit.rejected == 0
    assert np.max(np.abs(fit.camera.matrix - normalise_matrix(truth.matrix, X))) < 1e-9
    assert fit.camera.distortion["k1"] == pytest.approx(DIST["k1"], abs=1e-10)
    assert fit.camera.distortion["curve"] == pytest.approx(DIST["curve"], abs=1e-10)
    noisy = u + 0.1 * rng.standard_normal(u.shape)
    noisy[:6] += 40.0  # wrong readings
    fit = fit_sensor(0, X, noisy, distortion=("k1", "curve"), reference=DIST)
    assert fit.rejected == 6
    assert 0.08 < fit.rms < 0.12
    for k in ("k1", "curve"):  # within 4σ of the truth, σ the reported std
        assert abs(fit.camera.distortion[k] - DIST[k]) < 4 * fit.distortion_std[k]


def _trials(rng, cams, n_frames=(40, 30), noise=0.0, markers=4):
    trials = []
    for nf in n_frames:
        P = _volume(rng, nf * markers).reshape(nf, markers, 3)
        R = np.full((nf, markers, len(cams)), np.nan)
        for s, c in enumerate(cams):
            u, vis = c.reading_of(P.reshape(-1, 3))
            u = u + noise * rng.standard_normal(u.shape)
            R[:, :, s] = np.where(vis, u, np.nan).reshape(nf, markers)
        trials.append(PairedTrial(R, P))
    return trials


def test_paired_calibration_holds_out_a_trial_and_lists_failures():
    rng = np.random.default_rng(5)
    cams = _bar()
    trials = _trials(rng, cams)
    for t in trials:  # a fourth sensor that never saw anything
        object.__setattr__(t, "readings", np.concatenate([t.readings, np.full(t.readings.shape[:2] + (1,), np.nan)], 2))
    cal = calibrate_paired(trials, [0, 1, 2, 3])
    assert sorted(cal.fits) == [0, 1, 2] and 3 in cal.failed and "0 pairs" in cal.failed[3]
    assert cal.holdout["points"] == 30 * 4 and cal.holdout["rms_m"] < 1e-9
    X = trials[1].points[0, 0]
    assert np.max(np.abs(triangulate([f.camera for f in cal.fits.values()], trials[1].readings[0, 0, :3]) - X)) < 1e-9


def test_calibrate_cli_from_ndi_files(tmp_path, capsys):
    rng = np.random.default_rng(6)
    cams = _bar(DIST)
    args = []
    for k, t in enumerate(_trials(rng, cams, n_frames=(60, 40), noise=0.05, markers=5)):
        raw = np.where(np.isnan(t.readings), MISSING_VALUE, t.readings).astype(np.float32)
        write_ndi(tmp_path / f"R#00{k}.S05", NdiFile(raw, 100.0))
        write_ndi(tmp_path / f"C#00{k}.n3d", make_ndi_3d(t.points, 100.0))
        args += ["--readings", str(tmp_path / f"R#00{k}.S05"), "--points", str(tmp_path / f"C#00{k}.n3d")]
    out = tmp_path / "rig.yaml"
    rc = cli_main(
        ["calibrate", *args, "--distortion", "k1,curve", "--out", str(out), "--report", str(tmp_path / "r.json")]
    )
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "held-out check (fit on 1 trial(s), checked on the last): 200 points" in text
    rig, _ = read_rig(out)
    assert [c.kind for c in rig.cameras] == ["projective"] * 3
    assert all(0.03 < c.noise_px < 0.07 for c in rig.cameras)
    rc = cli_main(["calibrate", "--readings", args[1], "--out", str(out)])
    assert rc == 2 and "1 --readings but 0 --points" in capsys.readouterr().err


def test_tracking_with_distorting_projective_cameras_reevaluates_planes(tmp_path):
    from dataclasses import replace

    from graphmocap.io.scenario import load_scenario
    from graphmocap.io.take_io import read_take, write_take
    from graphmocap.sim.scenario import synthetic_take
    from graphmocap.tools.calibrate import track_reevaluated

    lin, _ = read_rig(REPO / "configs" / "rigs" / "ring_12.yaml")
    dist = {"center": 2048.0, "scale": 2048.0, "k1": 1e-3, "curve": 2e-3}
    rig = Rig(tuple(ProjectiveCamera.from_linear(c, dist) for c in lin.cameras))
    sc = load_scenario(REPO / "configs" / "scenarios" / "noise_free.yaml")
    from graphmocap.io.schema import read_bodies

    take = synthetic_take(sc, lin, read_bodies(REPO / "configs" / "bodies" / "plate_6.yaml"), frames=40)
    # the simulator knows pixel cameras: re-read every row's marker with its distorting projective twin
    from graphmocap.core.geometry import quat_to_rotmat
    from graphmocap.core.readings import planes_from_readings

    obs = take.observations
    b = take.bodies[0]
    pose = take.truth[b.name][obs.frame]
    Xw = np.einsum("nab,nb->na", quat_to_rotmat(pose[:, 3:]), b.points[b.index_of(obs.marker)]) + pose[:, :3]
    u = np.empty(len(obs))
    for cam in rig.cameras:
        m = obs.camera == cam.id
        u[m] = cam.reading_of(Xw[m])[0]
    n, d, sg = planes_from_readings(rig, obs.camera, u)
    take = replace(take, rig=rig, observations=replace(obs, normal=n, offset=d, sigma=sg, reading=u))
    write_take(take, tmp_path / "t", readings=u)
    back = read_take(tmp_path / "t")  # a readings take with a projective rig reads like any other
    assert [c.kind for c in back.rig.cameras] == ["projective"] * 12
    name = back.bodies[0].name
    truth = back.truth[name]

    def rmse(res):
        tr = res.tracks[name]
        return float(np.sqrt(np.mean(np.sum((tr.position[tr.valid] - truth[tr.valid, :3]) ** 2, axis=1))))

    one = track_reevaluated(back, passes=1)
    three = track_reevaluated(back, passes=3)
    assert rmse(three) < 1e-6 < rmse(one)  # planes at v = 0 are off by the curve term; re-evaluated they are exact


def test_calibrate_cli_from_a_readings_take_and_c3d(tmp_path, capsys):
    from graphmocap.cli.import_ndi import main as import_main
    from graphmocap.core.model import RigidBody
    from graphmocap.io.export import write_c3d
    from graphmocap.io.schema import write_bodies

    rng = np.random.default_rng(7)
    cams = _bar()
    rig = Rig(tuple(cams))
    write_rig(rig, tmp_path / "rig.yaml")
    (t,) = _trials(rng, cams, n_frames=(80,), markers=4)
    raw = np.where(np.isnan(t.readings), MISSING_VALUE, t.readings).astype(np.float32)
    write_ndi(tmp_path / "R.S05", NdiFile(raw, 100.0))
    # geometry does not matter for paired calibration, but a take's bodies carry its markers
    write_bodies([RigidBody("wand", np.arange(1, 5), np.eye(4, 3))], tmp_path / "b.yaml")
    assert (
        import_main(
            [
                "ndi",
                str(tmp_path / "R.S05"),
                "--rig",
                str(tmp_path / "rig.yaml"),
                "--bodies",
                str(tmp_path / "b.yaml"),
                "--out",
                str(tmp_path / "take"),
            ]
        )
        == 0
    )
    write_c3d(tmp_path / "p.c3d", [f"wand:{i}" for i in range(1, 5)], t.points, 100.0)
    out = tmp_path / "cal.yaml"
    assert (
        cli_main(
            ["calibrate", "--readings", str(tmp_path / "take"), "--points", str(tmp_path / "p.c3d"), "--out", str(out)]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "fit on frames [0, 60), checked on the remaining 20" in text
    got, _ = read_rig(out)
    X = t.points.reshape(-1, 3)
    for a, b in zip(cams, got.cameras, strict=True):  # float32 readings: ~1e-4 px
        assert np.max(np.abs(a.reading_of(X)[0] - b.reading_of(X)[0])) < 1e-2
