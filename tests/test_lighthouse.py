"""SteamVR Lighthouse support on recordings the tests write themselves: the camera model, the simulator and
libsurvive-format writer, ``graphmocap import survive`` and its faults, the calibration loop, reference
agreement, jitter."""

from __future__ import annotations

import gzip
import json

import numpy as np
import pytest

from graphmocap.cli.main import main
from graphmocap.core.geometry import so3_exp
from graphmocap.core.lighthouse import (
    TICKS_PER_SECOND,
    FactoryCal,
    LighthouseCamera,
    base_normal,
    reproject_angle,
    unwrap_timecodes,
)
from graphmocap.core.metrics import jitter, pose_errors
from graphmocap.core.model import LinearCamera, Rig
from graphmocap.core.readings import planes_from_readings
from graphmocap.io.errors import TakeFormatError
from graphmocap.io.schema import read_bodies, read_rig, write_bodies, write_rig
from graphmocap.io.survive import SurviveError, import_survive, read_survive_config, write_imported, write_recording
from graphmocap.io.take_io import read_reference, read_take
from graphmocap.sim.lighthouse import (
    lighthouse_stations,
    simulate_lighthouse,
    sphere_device,
    static_motion,
    sway_motion,
)
from graphmocap.tools.lighthouse_cal import angle_residuals, lighthouse_planes, marker_positions
from graphmocap.tools.reference import interpolate_reference, reference_agreement
from graphmocap.tools.track import run_method

CAL = {
    1: FactoryCal(phase=0.05, tilt=0.01, curve=-0.004, gibpha=2.3, gibmag=0.005),
    2: FactoryCal(phase=-0.007, tilt=0.046, curve=0.33, gibpha=2.7, gibmag=-0.0036, ogeephase=0.97, ogeemag=-0.22),
}


def _points(rng, n=400):
    """Station-frame points in front of the station, inside a ±45° cone."""
    q = np.c_[rng.uniform(-1, 1, (n, 2)), np.full(n, -1.0)] * rng.uniform(0.5, 4.0, (n, 1))
    return q


# ------------------------------------------------------------------------------------------- the model
@pytest.mark.parametrize("gen", [1, 2])
@pytest.mark.parametrize("axis", [0, 1])
def test_base_plane_contains_the_point_and_ideal_planes_are_the_documented_ones(gen, axis):
    rng = np.random.default_rng(1)
    q = _points(rng)
    cal = CAL[gen]
    theta = reproject_angle(q, gen, axis, cal.planar())
    n = base_normal(theta, gen, axis, cal)
    assert np.max(np.abs(np.einsum("ij,ij->i", n, q))) < 1e-12  # n·q = 0: phase and tilt keep a plane
    th0 = reproject_angle(q, gen, axis, FactoryCal())
    c, s = np.cos(th0), np.sin(th0)
    if gen == 1:
        want = np.c_[c, 0 * c, -s] if axis == 0 else np.c_[0 * c, c, s]
    else:
        want = np.c_[c, np.full_like(c, np.tan(np.pi / 6 * (1 if axis == 0 else -1))), -s]
    assert np.max(np.abs(np.einsum("ij,ij->i", want, q))) < 1e-12  # the README's ideal planes
    # the non-planar terms bend the surface: the base plane misses the point
    full = reproject_angle(q, gen, axis, cal)
    assert np.max(np.abs(full - theta)) > 1e-3


@pytest.mark.parametrize("gen", [1, 2])
def test_plane_sigma_is_the_plane_shift_per_angle(gen):
    """σ_plane = σ_θ·∂(distance)/∂θ, checked by central differences of the plane through the point."""
    rng = np.random.default_rng(2)
    R = so3_exp(np.array([0.3, -0.2, 0.5]))
    for axis in (0, 1):
        cam = LighthouseCamera(axis, [0.5, -1.0, 2.0], R, gen, axis, 0, CAL[gen], noise_rad=1e-3)
        p = cam.position + _points(rng, 50) @ R.T
        theta = cam.reading_of(p)[0] - cam.correction(p)  # the base-plane angle of each point
        h = 1e-6
        n1, d1 = cam.plane_of(theta + h)
        n0, d0 = cam.plane_of(theta - h)
        deriv = np.abs((np.einsum("ij,ij->i", n1, p) - d1) - (np.einsum("ij,ij->i", n0, p) - d0)) / (2 * h)
        np.testing.assert_allclose(cam.plane_sigma(p), 1e-3 * deriv, rtol=1e-6)


def test_correction_recovers_the_point_on_the_plane():
    rng = np.random.default_rng(3)
    for gen in (1, 2):
        for axis in (0, 1):
            cam = LighthouseCamera(axis, [0, 0, 0], np.eye(3), gen, axis, 0, CAL[gen])
            p = _points(rng, 100)
            ang, _ = cam.reading_of(p)
            n, d = cam.plane_of(ang, cam.correction(p))  # θ − δ(q) at the true point: its exact plane
            assert np.max(np.abs(np.einsum("ij,ij->i", n, p) - d)) < 1e-12
            n, d = cam.plane_of(ang)  # without the correction the plane misses by up to centimetres
            assert np.max(np.abs(np.einsum("ij,ij->i", n, p) - d)) > 1e-3


def test_unwrap_timecodes_wraps_and_rejects_jumps():
    rng = np.random.default_rng(4)
    t = np.sort(rng.uniform(0.0, 20.0, 3000))
    host = np.round(t / 0.004) * 0.004
    tc = (np.rint((t + 80.0) * TICKS_PER_SECOND).astype(np.int64) % (1 << 32)).astype(float)  # wraps at ~9.5 s
    tc[[10, 1500]] = [123.0, (tc[1500] + 3 * TICKS_PER_SECOND) % (1 << 32)]  # two lines jump
    time, ok, (a, b) = unwrap_timecodes(tc, host)
    assert np.flatnonzero(~ok).tolist() == [10, 1500]
    assert np.max(np.abs(time[ok] - t[ok])) < 1e-4  # the host's ±2 ms batching averages out
    assert abs(b - 1.0) < 1e-5


# ------------------------------------------------------------------------------------------- schema
def test_rig_yaml_round_trip_of_lighthouse_and_linear_cameras(tmp_path):
    lh = LighthouseCamera(3, [1.0, 2.0, 3.0], so3_exp(np.array([0.1, 0.2, 0.3])), 2, 1, 1, CAL[2], 4e-4)
    lin = LinearCamera(7, [0.0, 1.0, 2.0], np.eye(3), 1000.0, 512.0, 1024, 0.1)
    rig = Rig((lh, lin))
    write_rig(rig, tmp_path / "rig.yaml")
    text = (tmp_path / "rig.yaml").read_text()
    assert "kind: lighthouse" in text and text.count("kind:") == 1  # the linear camera keeps no kind
    back, nominal = read_rig(tmp_path / "rig.yaml")
    b0, b1 = back.cameras
    assert isinstance(b0, LighthouseCamera) and isinstance(b1, LinearCamera)
    assert (b0.id, b0.generation, b0.axis, b0.station, b0.noise_rad, b0.fcal) == (3, 2, 1, 1, 4e-4, CAL[2])
    np.testing.assert_array_equal(b0.rotation, lh.rotation)
    np.testing.assert_array_equal(b0.position, lh.position)
    assert (b1.id, b1.focal_length_px, b1.principal_point_px, b1.pixels, b1.noise_px) == (7, 1000.0, 512.0, 1024, 0.1)
    # the same angles give the same planes
    u = np.array([0.1, -0.2])
    np.testing.assert_array_equal(planes_from_readings(back, [3, 3], u)[0], planes_from_readings(rig, [3, 3], u)[0])


def test_rig_yaml_errors_name_the_line(tmp_path):
    f = tmp_path / "rig.yaml"
    f.write_text(
        "cameras:\n  - kind: lighthouse\n    id: 0\n    station: 0\n    generation: 3\n    axis: 0\n"
        "    position: [0, 0, 0]\n    rotation: [0, 0, 0, 1]\n"
    )
    with pytest.raises(TakeFormatError, match=r"rig.yaml:5: camera 0: generation must be 1 or 2"):
        read_rig(f)
    f.write_text("cameras:\n  - kind: fisheye\n    id: 0\n")
    with pytest.raises(TakeFormatError, match=r"rig.yaml:2: .*unknown camera kind 'fisheye'"):
        read_rig(f)


def test_bodies_yaml_keeps_normals(tmp_path):
    dev = sphere_device("T20", 6, 0.05, np.random.default_rng(0), static_motion([0, 0, 1]))
    write_bodies([dev.body(100)], tmp_path / "bodies.yaml")
    (b,) = read_bodies(tmp_path / "bodies.yaml")
    np.testing.assert_array_equal(b.normals, dev.normals)
    np.testing.assert_array_equal(b.points, dev.points)
    text = (tmp_path / "bodies.yaml").read_text()
    i = text.rfind("  105: [")  # the normals section comes after the markers
    (tmp_path / "bodies.yaml").write_text(text[:i] + "  999: [" + text[i + 8 :])
    with pytest.raises(TakeFormatError, match="normal for marker 999"):
        read_bodies(tmp_path / "bodies.yaml")


# ------------------------------------------------------------------------------------------- recordings
def _recording(gen, tmp, *, noise=0.0, moving=False, duration=1.0, seed=0, name="rec"):
    rng = np.random.default_rng(seed)
    motion = (
        sway_motion([0.1, 0.2, 0.9], [0.15, 0.1, 0.05], 0.5, 0.2)
        if moving
        else static_motion([0.1, 0.2, 0.9], [0.2, 0.1, 0.3])
    )
    devs = [sphere_device("T20", 24, 0.06, rng, motion)]
    rec = simulate_lighthouse(gen, lighthouse_stations(gen), devs, duration, rng, noise_rad=noise)
    path, _ = write_recording(rec, tmp / f"{name}{gen}.rec.gz")
    return rec, path


@pytest.fixture(scope="module")
def recs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("lh")
    return {gen: _recording(gen, tmp) for gen in (1, 2)} | {"tmp": tmp}


@pytest.mark.parametrize("gen", [1, 2])
def test_import_reads_back_what_was_simulated(recs, gen):
    rec, path = recs[gen]
    imp = import_survive(path)
    assert imp.warnings == []
    take = imp.take
    obs = take.observations
    h = rec.hits
    assert len(obs) == h["time"].size and take.meta["generation"] == gen
    assert take.rate_hz == {1: 30.0, 2: 50.0}[gen]
    # every hit back, with its angle bit-exact and its own time (the counter wrapped 1 s before the end)
    order = np.lexsort((h["sensor"], h["axis"], h["station"], np.round(h["time"], 6)))
    back = np.lexsort((obs.marker, obs.camera % 2, obs.camera // 2, np.round(obs.time, 6)))
    np.testing.assert_array_equal(obs.reading[back], h["angle"][order])
    # on the host clock: as good as the host's 4 ms batching lets the offset and rate be fitted over 1 s ...
    dt = obs.time[back] - h["time"][order]
    assert np.max(np.abs(dt)) < 2e-3
    # ... while the timecode keeps the hits' relative timing (what the smoothers use inside a frame): the
    # difference is one offset and one rate, to the 21 ns tick
    t_true = h["time"][order]
    fit = np.polyval(np.polyfit(t_true, dt, 1), t_true)
    assert np.max(np.abs(dt - fit)) < 1e-7
    np.testing.assert_array_equal(obs.camera[back], 2 * h["station"][order] + h["axis"][order])
    assert np.all(obs.time >= take.frame_times[obs.frame] - 1e-12)  # every plane at or after its frame time
    assert np.all(obs.time < take.frame_times[obs.frame] + 1.0 / take.rate_hz + 1e-12)
    # the device in the head frame (the file has it in the tracking reference frame)
    (body,) = take.bodies
    np.testing.assert_allclose(body.points, rec.devices[0].points, atol=1e-12)
    np.testing.assert_allclose(body.normals, rec.devices[0].normals, atol=1e-12)
    t_ref, p_ref = imp.reference["T20"]
    np.testing.assert_array_equal(t_ref, np.round(rec.poses["T20"][0], 6))
    np.testing.assert_allclose(p_ref, rec.poses["T20"][1], atol=1e-12)


def test_config_file_round_trip(recs):
    rec, path = recs[2]
    st = read_survive_config(path.with_name(path.name + ".json"))
    assert sorted(st) == [0, 1]
    for s in rec.stations:
        assert st[s.index].mode == s.mode and st[s.index].fcal == s.fcal
        np.testing.assert_allclose(st[s.index].rotation, s.rotation, atol=1e-12)


@pytest.mark.parametrize("gen", [1, 2])
def test_import_then_track_recovers_the_truth_noise_free(recs, gen):
    rec, path = recs[gen]
    out = write_imported(import_survive(path), recs["tmp"] / f"take{gen}")
    take = read_take(out)
    truth = rec.truth_at("T20", take.frame_times)
    res = run_method(take, "batch")
    tr = res.tracks["T20"]
    e, a = pose_errors(np.c_[tr.position, tr.quat], truth)
    assert np.all(tr.status != "failed")
    assert np.max(e) < 1e-8 and np.max(a) < 1e-8  # the calibration loop makes the planes exact
    cal = res.info["lighthouse_calibration"]
    assert cal["mode"] == "full" and cal["max_change_rad"][-1] < 1e-6
    base = run_method(take, "batch", {"lighthouse": {"calibration": "base"}}).tracks["T20"]
    e0, _ = pose_errors(np.c_[base.position, base.quat], truth)
    assert np.median(e0) > 5e-4  # without the non-planar terms the pose is biased (≈ 1–10 mm)
    r = angle_residuals(take, res)
    assert all(v["rms_mrad"] < 1e-5 for v in r.values())
    r0 = angle_residuals(take, res, calibrated=False)
    assert all(v["median_mrad"] > 1.0 for v in r0.values())


def test_noisy_moving_lh2_all_methods_track_to_the_noise(tmp_path):
    rec, path = _recording(2, tmp_path, noise=2e-4, moving=True, duration=0.6, seed=5)
    take = read_take(write_imported(import_survive(path), tmp_path / "take"))
    truth = rec.truth_at("T20", take.frame_times)
    for method in ("baseline", "fixed-lag", "batch"):
        tr = run_method(take, method).tracks["T20"]
        e, _ = pose_errors(np.c_[tr.position, tr.quat], truth)
        rms = np.sqrt(np.nanmean(e[5:] ** 2))
        # 0.2 mrad at ~2.5 m is 0.5 mm per plane, ~30 planes a frame: the smoothers, which place every hit at
        # its own time, stay under 1 mm (measured 0.35 / 0.50 mm); the baseline puts all of a frame's hits at
        # the frame time, so it also carries the motion within a frame (~0.47 m/s · 10 ms; measured 4.4 mm)
        assert rms < {"baseline": 8e-3, "fixed-lag": 1e-3, "batch": 1e-3}[method], (method, rms)
        assert np.all(tr.status != "failed")


def test_marker_positions_interpolate_in_time(recs):
    rec, path = recs[1]
    take = import_survive(path).take
    res = run_method(take, "baseline")
    pos = marker_positions(take, res)
    # static device: every hit's photodiode where the truth has it
    (body,) = take.bodies
    R, t = rec.devices[0].motion(np.zeros(1))
    want = body.points[body.index_of(take.observations.marker)] @ R[0].T + t[0]
    assert np.max(np.abs(pos - want)) < 1e-8
    new, corr = lighthouse_planes(take, pos, "full")
    assert np.max(np.abs(corr)) > 1e-4 and np.all(np.isfinite(new.observations.sigma))


# ------------------------------------------------------------------------------------------- the CLI and faults
def test_cli_import_stations_span_and_ids(recs, tmp_path):
    rec, path = recs[2]
    out = tmp_path / "t"
    assert (
        main(
            ["import", "survive", str(path), "--out", str(out), "--stations", "1", "--span", "0.2,0.6", "--rate", "40"]
        )
        == 0
    )
    take = read_take(out)
    assert take.rig.ids.tolist() == [2, 3]  # a camera keeps its ID: 2·station + axis
    assert set(np.unique(take.observations.camera)) <= {2, 3}
    assert take.rate_hz == 40.0
    assert take.observations.time.min() >= 0.2 and take.observations.time.max() <= 0.6
    t_ref, _ = read_reference(out)["T20"]
    assert t_ref.min() >= 0.2 and t_ref.max() <= 0.6
    assert main(["info", str(out)]) == 0


def test_cli_unknown_device_or_station_is_exit_2_and_writes_nothing(recs, tmp_path, capsys):
    _, path = recs[2]
    out = tmp_path / "none"
    assert main(["import", "survive", str(path), "--out", str(out), "--devices", "KN7"]) == 2
    err = capsys.readouterr().err
    assert "unknown device 'KN7'" in err and len(err.strip().splitlines()) == 1
    assert main(["import", "survive", str(path), "--out", str(out), "--stations", "0,5"]) == 2
    assert "unknown station 5" in capsys.readouterr().err
    assert not out.exists()


def _rewrite(src, dst, edit):
    lines = gzip.open(src, "rt").read().splitlines(keepends=True)
    lines = edit(lines)
    with gzip.open(dst, "wt") as fh:
        fh.writelines(lines)
    dst.with_name(dst.name + ".json").write_bytes(src.with_name(src.name + ".json").read_bytes())
    return dst


def test_malformed_lines_are_counted_per_kind_with_file_and_line(recs, tmp_path):
    _, path = recs[2]
    bad_lines = {}

    def edit(lines):
        b_rows = [i for i, s in enumerate(lines) if " B " in s]
        p_rows = [i for i, s in enumerate(lines) if " POSE " in s]
        lines[b_rows[3]] = lines[b_rows[3]].replace(" B ", " B x ", 1)  # an extra field
        lines[b_rows[7]] = " ".join(lines[b_rows[7]].split()[:-1]) + " oops\n"  # a non-number angle
        lines[b_rows[9]] = " ".join(lines[b_rows[9]].split()[:-1]) + " nan\n"  # a non-finite angle
        lines[p_rows[2]] = lines[p_rows[2]].split(" POSE ")[0] + " POSE 1 2\n"
        bad_lines["B"] = b_rows[3] + 1
        bad_lines["POSE"] = p_rows[2] + 1
        return lines

    src = _rewrite(path, tmp_path / "bad.rec.gz", edit)
    imp = import_survive(src)
    assert imp.counts["malformed_B"] == 2 and imp.counts["malformed_POSE"] == 1
    assert imp.counts["dropped_nonfinite_angle"] == 1
    msgs = "\n".join(imp.warnings)
    assert f"bad.rec.gz:{bad_lines['B']}: 2 malformed B line(s)" in msgs
    assert f"bad.rec.gz:{bad_lines['POSE']}: 1 malformed POSE line(s)" in msgs
    assert "1 hits with a non-finite angle dropped" in msgs
    assert len(imp.warnings) == 3
    assert len(imp.take.observations) == len(import_survive(path).take.observations) - 3


def test_cut_off_gzip_gives_one_warning_and_a_take_of_what_was_read(recs, tmp_path, capsys):
    _, path = recs[2]
    data = path.read_bytes()
    cut = tmp_path / "cut.rec.gz"
    cut.write_bytes(data[: len(data) * 2 // 3])
    cut.with_name(cut.name + ".json").write_bytes(path.with_name(path.name + ".json").read_bytes())
    imp = import_survive(cut)
    cut_msgs = [w for w in imp.warnings if "cut off" in w]
    assert len(cut_msgs) == 1 and f"after {imp.counts['lines_read']} lines" in cut_msgs[0]
    full = import_survive(path).take
    assert 0 < len(imp.take.observations) < len(full.observations)
    out = tmp_path / "cut_take"
    assert main(["import", "survive", str(cut), "--out", str(out)]) == 0
    assert capsys.readouterr().err.count("cut off") == 1
    assert len(read_take(out).observations) == len(imp.take.observations)


def test_timecode_jumps_are_dropped_and_counted(recs, tmp_path):
    _, path = recs[1]

    def edit(lines):
        a_rows = [i for i, s in enumerate(lines) if " A " in s]
        for i in a_rows[100:103]:
            f = lines[i].split()
            f[5] = str((int(f[5]) + int(7 * TICKS_PER_SECOND)) % (1 << 32))  # 7 s off the host time
            lines[i] = " ".join(f) + "\n"
        return lines

    imp = import_survive(_rewrite(path, tmp_path / "jump.rec.gz", edit))
    assert imp.counts["dropped_timecode"] == 3
    assert any("3 hits whose timecode disagrees" in w for w in imp.warnings)


def test_bad_config_is_an_error_naming_the_file(recs, tmp_path):
    _, path = recs[2]
    src = tmp_path / "c.rec.gz"
    src.write_bytes(path.read_bytes())
    src.with_name(src.name + ".json").write_text('"lighthouse0":{ "pose": ["1", "2"] }')
    with pytest.raises(SurviveError, match=r"c.rec.gz.json: station block 'lighthouse0'"):
        import_survive(src)
    with pytest.raises(SurviveError, match="config file not found"):
        import_survive(src, config=tmp_path / "missing.json")


# ------------------------------------------------------------------------------------------- reference, jitter
def test_reference_interpolation_and_agreement():
    t = np.array([0.0, 0.1, 0.2, 0.5])
    q = np.array([[0, 0, 0, 1.0], [0, 0, np.sin(0.05), np.cos(0.05)], [0, 0, np.sin(0.1), np.cos(0.1)], [0, 0, 0, 1.0]])
    poses = np.c_[np.c_[t, 2 * t, 0 * t], q]
    got = interpolate_reference(t, poses, np.array([0.05, 0.2, 0.3, -1.0]))
    np.testing.assert_allclose(got[0], [0.05, 0.1, 0, 0, 0, np.sin(0.025), np.cos(0.025)], atol=1e-12)
    np.testing.assert_allclose(got[1], poses[2], atol=1e-12)
    assert np.all(np.isnan(got[2])) and np.all(np.isnan(got[3]))  # a 0.3 s gap; before the first sample
    from graphmocap.core.result import BodyTrack

    tr = BodyTrack.empty("b", np.array([0.05, 0.15, 0.3]))
    tr.position[:] = [[0.05, 0.1, 0.003], [0.15, 0.3, 0.0], [0.0, 0.0, 0.0]]
    tr.quat[:] = [[0, 0, np.sin(0.025), np.cos(0.025)], [0, 0, np.sin(0.075), np.cos(0.075)], [0, 0, 0, 1]]
    tr.status[:] = "solved"
    a = reference_agreement(tr, t, poses)
    assert a["reference_frames"] == 2
    assert a["reference_rms_mm"] == pytest.approx(np.sqrt(3.0**2 / 2), rel=1e-9)
    assert a["reference_rot_rms_deg"] < 1e-9


def test_jitter_over_the_last_60_percent():
    t = np.arange(100) * 0.01
    p = np.zeros((100, 3))
    p[:40, 0] = 1.0  # the first 40 % moves away: outside the window
    p[40:, 1] = np.where(np.arange(60) % 2, 0.001, -0.001)
    q = np.tile([0.0, 0.0, 0.0, 1.0], (100, 1))
    j = jitter(t, p, q)
    assert j["frames"] == 61 or j["frames"] == 60
    assert j["position_rms_mm"] == pytest.approx(1.0, rel=2e-2)
    assert j["rotation_rms_deg"] == 0.0


def test_compare_json_has_reference_keys(recs, tmp_path, capsys):
    _, path = recs[2]
    out = tmp_path / "cmp"
    assert main(["import", "survive", str(path), "--out", str(out), "--span", "0,0.4"]) == 0
    capsys.readouterr()
    assert main(["compare", str(out), "--methods", "baseline", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    row = rep["bodies"]["T20"]["baseline"]
    assert row["reference_frames"] > 10 and row["reference_rms_mm"] < 1e-6
    assert {"reference_p95_mm", "reference_rot_rms_deg"} <= set(row)


def test_rig_planes_of_a_lighthouse_rig_match_planes_from_readings():
    from graphmocap.core.readings import RigPlanes

    cams = lighthouse_stations(2)[0].cameras(2, 5e-4) + lighthouse_stations(2)[1].cameras(2, 5e-4)
    rig = Rig(tuple(cams))
    rp = RigPlanes(rig, 2.5)
    assert rp.generic
    cam_ids = np.array([3, 0, 2, 1, 3])
    u = np.array([0.1, -0.2, 0.05, 0.3, -0.01])
    n, d, s = rp.planes(rp.index(cam_ids), u)
    n0, d0, s0 = planes_from_readings(rig, cam_ids, u, 2.5)
    np.testing.assert_array_equal(n, n0)
    np.testing.assert_array_equal(d, d0)
    np.testing.assert_array_equal(s, s0)
    assert np.allclose(s, 5e-4 * 2.5)


def test_one_station_frames_are_counted(recs):
    from graphmocap.tools.lighthouse_cal import one_station_frames

    _, path = recs[2]
    both = import_survive(path).take
    one = import_survive(path, stations=[1]).take
    assert one_station_frames(one)["T20"] == int(np.sum(np.bincount(one.observations.frame) >= 6))
    assert one_station_frames(both)["T20"] < both.n_frames // 4


def test_evaluate_without_truth_reports_the_reference(recs, tmp_path, capsys):
    _, path = recs[2]
    take = tmp_path / "ev"
    assert main(["import", "survive", str(path), "--out", str(take), "--span", "0,0.4"]) == 0
    assert main(["track", str(take), "--method", "baseline", "--out", str(tmp_path / "res")]) == 0
    capsys.readouterr()
    assert main(["evaluate", str(tmp_path / "res"), str(take), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["bodies"] == {} and rep["reference"]["T20"]["reference_frames"] > 10
    assert main(["evaluate", str(tmp_path / "res"), str(take)]) == 0
    assert "agreement with the recording's own poses" in capsys.readouterr().out
