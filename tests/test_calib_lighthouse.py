"""Lighthouse station refinement: the station-plane factor's Jacobians, exact recovery of perturbed stations from a
noise-free simulated recording, the reported degenerate cases, ``calibrate TAKE --rig`` / ``--apply``, and a short
span of the shared tracker-bad-tracking recording (skipped when absent)."""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import S, X

from graphmocap.calib.lighthouse import (
    fill_poses,
    refine_stations,
    rig_with_station_poses,
    station_poses,
    station_residuals,
)
from graphmocap.cli.main import main
from graphmocap.core.model import Rig
from graphmocap.factors.kernels import weight
from graphmocap.factors.lighthouse_station import StationPlaneFrameFactor
from graphmocap.io.schema import read_rig, write_rig
from graphmocap.io.survive import import_survive, write_imported, write_recording
from graphmocap.io.take_io import read_take
from graphmocap.sim.lighthouse import lighthouse_stations, simulate_lighthouse, sphere_device
from graphmocap.tools.calibrate import apply_station_poses

REPO = Path(__file__).resolve().parents[1]


# ------------------------------------------------------------------------------------------- the factor
def _numerical(factor: gtsam.CustomFactor, values: gtsam.Values, h: float = 1e-6) -> list[np.ndarray]:
    """Central differences on the manifold: ``(e(x ⊕ hδ) − e(x ⊕ −hδ)) / 2h`` per tangent direction."""
    out = []
    for key in factor.keys():
        x0 = values.atPose3(key)
        J = np.empty((factor.dim(), 6))
        for i in range(6):
            d = np.zeros(6)
            d[i] = h
            vp, vm = gtsam.Values(values), gtsam.Values(values)
            vp.update(key, x0.retract(d))
            vm.update(key, x0.retract(-d))
            J[:, i] = (factor.unwhitenedError(vp) - factor.unwhitenedError(vm)) / (2 * h)
        out.append(J)
    return out


def _analytic(factor: gtsam.CustomFactor, values: gtsam.Values) -> list[np.ndarray]:
    A, _ = factor.linearize(values).jacobian()
    return [A[:, 6 * i : 6 * i + 6] for i in range(len(factor.keys()))]


def _station(c, target=(0.0, 0.0, 1.0)) -> gtsam.Pose3:
    c = np.asarray(c, float)
    z = -(np.asarray(target) - c)
    z /= np.linalg.norm(z)
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x)
    return gtsam.Pose3(gtsam.Rot3(np.column_stack([x, np.cross(z, x), z])), c)


@pytest.mark.parametrize("where", ["generic", "w_zero", "on_axis", "robust_tail"])
def test_station_factor_jacobians_match_central_differences(where):
    rng = np.random.default_rng(3)
    pose0 = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(0, 0.4, 3)), np.array([0.1, -0.2, 1.0]))
    pose1 = pose0.compose(gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(0, 0.05, 3)), rng.normal(0, 0.02, 3)))
    stations = [_station([2.5, 0.3, 2.0]), _station([-2.0, 1.5, 2.2]), _station([0.4, -2.6, 1.9])]
    n = 12
    Xb = rng.normal(0, 0.06, (n, 3))
    st = np.arange(n) % 3
    w = rng.uniform(0, 1, n) if where != "w_zero" else np.zeros(n)
    w[:2] = [0.0, 1.0] if where != "w_zero" else 0.0  # both ends of the interval
    normal = rng.normal(0, 1, (n, 3))
    if where == "on_axis":  # planes through the station's optical axis (−Z): n ⟂ z, the point on the axis
        normal[:, 2] = 0.0
        Xb[:] = 0.0
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    sigma = np.full(n, 1e-3)
    kernel = "cauchy" if where == "robust_tail" else "none"
    keys = [S(0), None, S(2)]  # station 1 a constant
    key1 = None if where == "w_zero" else X(1)
    f = StationPlaneFrameFactor(X(0), key1, None, Xb, w, normal, sigma, st, keys, stations, kernel, 2.0)
    plain = StationPlaneFrameFactor(X(0), key1, None, Xb, w, normal, sigma, st, keys, stations, "none")
    values = gtsam.Values()
    values.insert(X(0), pose0)
    if key1 is not None:
        values.insert(X(1), pose1)
    values.insert(S(0), stations[0].retract(rng.normal(0, 0.01, 6)))
    values.insert(S(2), stations[2].retract(rng.normal(0, 0.01, 6)))
    expect_keys = [X(0)] + ([X(1)] if key1 is not None else []) + [S(0), S(2)]
    assert list(f.keys()) == expect_keys
    z = np.asarray(plain.unwhitenedError(values))
    assert np.all(np.abs(z) > 0.5)  # non-zero residuals (the planes are random)
    sw = np.sqrt(weight(z, "cauchy", 2.0)) if where == "robust_tail" else np.ones(n)
    if where == "robust_tail":
        assert np.min(sw) < 0.9  # rows in the kernel's tail
    np.testing.assert_allclose(np.asarray(f.unwhitenedError(values)), sw * z, rtol=1e-12)
    for a, n0 in zip(_analytic(f, values), _numerical(plain, values), strict=True):
        tol = 1e-5 * max(1.0, np.max(np.abs(n0)))
        np.testing.assert_allclose(a, sw[:, None] * n0, atol=tol, rtol=1e-5)  # √w(z)·∂(e/σ), w held constant


def test_station_factor_rejects_bad_input():
    st = [gtsam.Pose3()]
    with pytest.raises(ValueError, match="same non-zero length"):
        StationPlaneFrameFactor(
            X(0), None, None, np.zeros((2, 3)), np.zeros(3), np.ones((2, 3)), np.ones(2), [0, 0], [S(0)], st
        )
    with pytest.raises(ValueError, match="next frame"):
        StationPlaneFrameFactor(X(0), None, None, np.zeros((1, 3)), [0.5], [[1.0, 0, 0]], [1.0], [0], [S(0)], st)
    with pytest.raises(ValueError, match="positive"):
        StationPlaneFrameFactor(X(0), None, None, np.zeros((1, 3)), [0.0], [[1.0, 0, 0]], [0.0], [0], [S(0)], st)


# ------------------------------------------------------------------------------------------- simulate, recover
def _linear_motion(p0, v, rotvec):
    """Constant velocity, fixed orientation: a photodiode moves linearly in time, so the interpolation between
    frames and the WNOA prior are exact (noise free, the truth is a zero of every residual)."""
    R0 = gtsam.Rot3.Expmap(np.asarray(rotvec, float)).matrix()

    def motion(t):
        t = np.asarray(t, float).reshape(-1)
        return np.broadcast_to(R0, (t.size, 3, 3)).copy(), np.asarray(p0) + t[:, None] * np.asarray(v)

    return motion


@pytest.fixture(scope="module")
def sim_take(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("lhcal")
    rng = np.random.default_rng(5)
    dev = sphere_device("WM0", 24, 0.07, rng, _linear_motion([-0.25, -0.1, 0.8], [0.1, 0.04, 0.03], [0.3, -0.2, 0.5]))
    stations = lighthouse_stations(2, 4)
    rec = simulate_lighthouse(2, stations, [dev], 1.2, rng)
    path, _ = write_recording(rec, tmp / "sim.rec.gz")
    imp = import_survive(path)
    return rec, imp, path, tmp


def _perturbed(rig, rng, stations=(1, 2, 3), trans=0.06, rot=0.03):
    poses = station_poses(rig)
    new = {
        s: p.compose(gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(0, rot, 3)), rng.normal(0, trans, 3)))
        for s, p in poses.items()
        if s in stations
    }
    return rig_with_station_poses(rig, new)


def _truth_poses(rec, take, rng, noise_m=0.0):
    # the importer's frame times are on the host clock (≈ the true clock to the 4 ms batching): the initial poses
    # only need to be near
    p = rec.truth_at("WM0", take.frame_times)
    p[:, :3] += rng.normal(0, noise_m, p[:, :3].shape) if noise_m else 0.0
    return p


def test_refinement_recovers_perturbed_stations_from_a_noise_free_recording(sim_take):
    rec, imp, _, _ = sim_take
    take = imp.take
    rng = np.random.default_rng(1)
    true = station_poses(take.rig)
    start = replace(take, rig=_perturbed(take.rig, rng))  # 6 cm / 30 mrad per axis: centimetres off, as the .json
    init = _truth_poses(rec, take, rng, noise_m=0.005)
    res = refine_stations(start, take.bodies[0], init, max_rounds=12, tol_rad=1e-11, tol_m=1e-11)
    got = station_poses(res.rig)
    # the floor is the data's own: the 48 MHz timecode (21 ns ticks) at 0.11 m/s places a hit to ~2e-9 m
    for s in (1, 2, 3):
        d = true[s].between(got[s])
        assert np.linalg.norm(d.translation()) < 1e-8, s
        assert np.linalg.norm(gtsam.Rot3.Logmap(d.rotation())) < 1e-8, s
        sc = res.stations[s]
        assert sc.refined and sc.rms_after < 1e-5 < 1.0 < sc.rms_before  # mrad
        assert np.all(np.isfinite(sc.std)) and np.all(sc.std > 0)
    assert not res.stations[0].refined and res.stations[0].reason == "fixed (gauge)"
    assert got[0].equals(true[0], 0.0)
    ok = np.all(np.isfinite(res.poses), axis=1)
    hit_frames = np.unique(take.observations.frame)
    assert ok.sum() == res.frames_used and np.all(ok[hit_frames[0] : hit_frames[-1] + 1])  # first to last hit


def test_refinement_reports_unseen_and_fixed_stations(sim_take):
    rec, imp, _, _ = sim_take
    take = imp.take
    rng = np.random.default_rng(2)
    init = _truth_poses(rec, take, rng)
    body = take.bodies[0]
    # every station fixed or unseen: nothing to refine is an error, not a silent no-op
    with pytest.raises(ValueError, match="nothing to refine"):
        refine_stations(take, body, init, fix=[1], min_hits=10**6)  # no station has 10⁶ hits
    with pytest.raises(ValueError, match="nothing to refine"):
        refine_stations(take, body, init, fix=[0, 1, 2, 3])
    with pytest.raises(ValueError, match=r"fixed station\(s\) \[7\] not in the rig"):
        refine_stations(take, body, init, fix=[7])
    with pytest.raises(ValueError, match="no pose"):
        refine_stations(take, body, np.full_like(init, np.nan))
    obs = take.observations
    blind = replace(take, observations=obs.select(obs.camera // 2 != 3))  # station 3 sees nothing
    res = refine_stations(blind, body, init, covariances=False, max_rounds=3)
    st3 = res.stations[3]
    assert not st3.refined and st3.reason.startswith("0 hits") and st3.hits == 0
    assert np.all(st3.d_position == 0)


def test_fill_poses_takes_the_nearest_valid_frame():
    p = np.full((5, 7), np.nan)
    p[1] = 1.0
    p[4] = 4.0
    out = fill_poses(p)
    np.testing.assert_array_equal(out[:, 0], [1, 1, 1, 4, 4])


def test_calibrate_cli_refines_stations_and_applies_them(sim_take, capsys):
    rec, imp, path, tmp = sim_take
    take_dir = write_imported(imp, tmp / "take")
    rig, nominal = read_rig(take_dir / "rig.yaml")
    bad = _perturbed(rig, np.random.default_rng(4), trans=0.02, rot=0.01)
    write_rig(bad, tmp / "bad.yaml", nominal)
    out = tmp / "refined.yaml"
    # an intrinsics request is refused with a clear error (exit 2): the factory terms stay fixed
    assert (
        main(
            [
                "calibrate",
                str(take_dir),
                "--rig",
                str(tmp / "bad.yaml"),
                "--out",
                str(out),
                "--refine",
                "pose,intrinsics",
            ]
        )
        == 2
    )
    assert "refines only the station poses" in capsys.readouterr().err
    code = main(
        [
            "calibrate",
            str(take_dir),
            "--rig",
            str(tmp / "bad.yaml"),
            "--out",
            str(out),
            "--refine",
            "pose",
            "--init",
            "baseline",
        ]
    )
    assert code == 0
    text = capsys.readouterr().out
    assert "station(s) [0] fixed" in text and f"wrote {out}" in text
    got = station_poses(read_rig(out)[0])
    true = station_poses(rig)
    for s in (1, 2, 3):  # noise free: back to the truth (the baseline's initial track is off by millimetres)
        assert np.linalg.norm(true[s].between(got[s]).translation()) < 1e-6
    # --apply: a take imported with --stations 2,3 gets the refined poses of stations 2 and 3, camera IDs kept
    imp23 = import_survive(path, stations="2,3")
    t23 = write_imported(imp23, tmp / "take23")
    write_rig(rig_with_station_poses(imp23.take.rig, station_poses(bad)), t23 / "rig.yaml")
    bad23 = t23
    assert main(["calibrate", str(bad23), "--apply", str(out), "--out", str(tmp / "take23b")]) == 0
    moved = station_poses(read_take(tmp / "take23b").rig)
    assert sorted(moved) == [2, 3]
    for s in (2, 3):
        assert moved[s].equals(got[s], 1e-8)
    assert sorted(read_take(tmp / "take23b").rig.ids.tolist()) == [4, 5, 6, 7]
    assert main(["calibrate", str(bad23), "--apply", str(out)]) == 0  # in place
    assert station_poses(read_take(bad23).rig)[3].equals(got[3], 1e-8)
    # a refined rig without the take's stations is an error naming it
    write_rig(Rig(tuple(c for c in read_rig(out)[0].cameras if c.station < 2)), tmp / "r01.yaml")
    assert main(["calibrate", str(bad23), "--apply", str(tmp / "r01.yaml")]) == 2
    assert "lacks station(s) [2, 3]" in capsys.readouterr().err


def test_apply_station_poses_keeps_cameras_and_factory_terms(sim_take):
    _, imp, path, _ = sim_take
    imp01 = import_survive(path, stations="0,1")
    refined = _perturbed(imp.take.rig, np.random.default_rng(9))
    t = apply_station_poses(imp01.take, refined)
    assert [c.id for c in t.rig.cameras] == [c.id for c in imp01.take.rig.cameras]
    for c0, c1 in zip(imp01.take.rig.cameras, t.rig.cameras, strict=True):
        assert c0.fcal == c1.fcal and c0.station == c1.station
    assert station_poses(t.rig)[1].equals(station_poses(refined)[1], 0.0)


# ------------------------------------------------------------------------------------------- the shared recording
def _lighthouse_dir() -> Path | None:
    for d in (
        os.environ.get("GRAPHMOCAP_LIGHTHOUSE_DIR"),
        REPO.parent / "shared/data/lighthouse",
        "/work/shared/data/lighthouse",
    ):
        if d and (Path(d) / "tracker-bad-tracking.rec.gz").is_file():
            return Path(d)
    return None


def test_refinement_on_a_short_span_of_tracker_bad_tracking():
    d = _lighthouse_dir()
    if d is None:
        pytest.skip("tracker-bad-tracking.rec.gz not found (GRAPHMOCAP_LIGHTHOUSE_DIR, ../shared/data/lighthouse)")
    from graphmocap.tools.calibrate import initial_track

    take = import_survive(d / "tracker-bad-tracking.rec.gz", span=(4.0, 6.0)).take
    body = take.bodies[0]
    init = initial_track(take, body.name, "baseline")
    res = refine_stations(take, body, init, max_rounds=4, covariances=False)
    # the .json poses are centimetres off on this recording: the corrections are large and the angles then fit
    moved = [np.linalg.norm(s.d_position) for s in res.stations if s.refined]
    assert len(moved) == 3 and min(moved) > 0.02
    for s in res.stations:
        assert s.median_after < 0.5 < s.median_before  # mrad
    after = station_residuals(replace(take, rig=res.rig), body, res.poses)
    assert all(v["median_mrad"] < 0.5 for v in after.values())
