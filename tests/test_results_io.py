"""Result folders (TUM + CSV + take files + result.json) and TUM files: round trips and clear errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from graphmocap.core.model import LinearCamera, Observations, Rig, RigidBody, Take
from graphmocap.core.result import BodyTrack, TrackResult
from graphmocap.io.errors import TakeFormatError
from graphmocap.io.results import RESULT_COLUMNS, STD_COLUMNS, read_result, write_result
from graphmocap.io.tum import TUM_HEADER, read_tum, write_tum

RATE = 250.0
START = 1.5
F = 30


def make_take(rng: np.random.Generator) -> Take:
    bodies = (
        RigidBody("wand", np.array([1, 2, 3]), rng.normal(size=(3, 3)) * 0.1),
        RigidBody("box", np.array([7, 5, 6, 4]), rng.normal(size=(4, 3)) * 0.1),
    )
    rig = Rig((LinearCamera(3, [1.0, 2.0, 3.0], [0.0, 0.0, 0.0, 1.0], 900.0, 500.0, 1000, 0.2),))
    obs = Observations.empty()
    return Take(RATE, F, START, bodies, obs, rig, {}, {"scenario": "results-test"})


def make_track(rng: np.random.Generator, name: str, times: np.ndarray, *, std: bool, realtime: bool) -> BodyTrack:
    t = BodyTrack.empty(name, times)
    ok = np.ones(F, bool)
    ok[[0, 1, 13, 29]] = False  # failed frames, also the last
    t.status[ok] = "solved"
    t.status[[5, 6]] = "predicted"
    t.status[[9]] = "extrapolated"
    t.position[ok] = rng.normal(size=(ok.sum(), 3))
    q = rng.normal(size=(ok.sum(), 4))
    t.quat[ok] = q / np.linalg.norm(q, axis=1, keepdims=True)
    t.planes_used[ok] = rng.integers(6, 40, ok.sum())
    t.planes_rejected[ok] = rng.integers(0, 3, ok.sum())
    t.residual_rms_m[ok] = rng.uniform(1e-5, 1e-3, ok.sum())
    t.residual_rms_m[[5, 6]] = np.nan  # predicted frames: no planes used
    t.iterations[ok] = rng.integers(1, 5, ok.sum())
    if std:
        s = np.full((F, 6), np.nan)
        s[ok] = rng.uniform(1e-4, 1e-2, (ok.sum(), 6))
        t.std = s
    t.flagged = [(2, 3, 7), (2, 3, 99), (10, 1, 4), (27, 3, 5)]
    if realtime:
        p = np.full((F, 3), np.nan)
        qq = np.full((F, 4), np.nan)
        p[3:25] = rng.normal(size=(22, 3))
        r = rng.normal(size=(22, 4))
        qq[3:25] = r / np.linalg.norm(r, axis=1, keepdims=True)
        t.extra = {"realtime_position": p, "realtime_quat": qq}
    return t


def make_result(rng: np.random.Generator, take: Take) -> TrackResult:
    times = take.frame_times
    tracks = {
        "wand": make_track(rng, "wand", times, std=True, realtime=True),
        "box": make_track(rng, "box", times, std=False, realtime=False),
    }
    info = {
        "latency_ms": np.array([0.5, 1.25]),
        "p99": np.float64(2.5),
        "window": np.int64(20),
        "nan_value": float("nan"),
        "settings": {"lag_s": 0.1, 3: "int key"},
        "not_serialisable": object(),
    }
    return TrackResult("fixed-lag", tracks, seconds=1.234, info=info)


def assert_same_track(a: BodyTrack, b: BodyTrack) -> None:
    assert a.body == b.body
    for f in ("time", "position", "quat", "residual_rms_m"):
        assert np.array_equal(getattr(a, f), getattr(b, f), equal_nan=True), f
    for f in ("status", "planes_used", "planes_rejected", "iterations"):
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
    assert (a.std is None) == (b.std is None)
    if a.std is not None:
        assert np.array_equal(a.std, b.std, equal_nan=True)
    assert a.flagged == b.flagged


def test_result_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(21)
    take = make_take(rng)
    res = make_result(rng, take)
    write_result(res, tmp_path / "out", take)
    back, bodies, rate, start = read_result(tmp_path / "out")
    assert (rate, start) == (RATE, START)
    assert [b.name for b in bodies] == ["wand", "box"]
    assert all(np.array_equal(a.points, b.points) for a, b in zip(take.bodies, bodies, strict=True))
    assert np.array_equal(bodies[1].marker_ids, [7, 5, 6, 4])
    assert back.method == "fixed-lag" and back.seconds == 1.234
    assert back.info == {
        "latency_ms": [0.5, 1.25],
        "p99": 2.5,
        "window": 20,
        "nan_value": None,
        "settings": {"lag_s": 0.1, "3": "int key"},
    }
    assert list(back.tracks) == ["wand", "box"]
    for name in res.tracks:
        assert_same_track(res.tracks[name], back.tracks[name])
    rt = back.tracks["wand"].extra
    assert np.array_equal(rt["realtime_position"], res.tracks["wand"].extra["realtime_position"], equal_nan=True)
    assert np.array_equal(rt["realtime_quat"], res.tracks["wand"].extra["realtime_quat"], equal_nan=True)
    assert back.tracks["box"].extra == {}
    assert not (tmp_path / "out" / "box.realtime.tum").exists()
    for f in ("take.yaml", "bodies.yaml", "rig.yaml", "result.json", "wand.tum", "box.csv"):
        assert (tmp_path / "out" / f).exists(), f


def test_result_csv_layout(tmp_path: Path) -> None:
    rng = np.random.default_rng(22)
    take = make_take(rng)
    res = make_result(rng, take)
    write_result(res, tmp_path, take)
    lines = (tmp_path / "wand.csv").read_text().splitlines()
    assert lines[0] == ",".join(RESULT_COLUMNS + STD_COLUMNS + ("flagged",))
    assert (tmp_path / "box.csv").read_text().splitlines()[0] == ",".join(RESULT_COLUMNS + ("flagged",))
    assert len(lines) == F + 1  # every frame
    failed = lines[1 + 13].split(",")
    assert failed[0] == "13" and failed[9] == "failed"
    assert failed[2:9] == [""] * 7  # empty pose fields
    assert lines[1 + 2].split(",")[-1] == "3:7;3:99"
    assert lines[1 + 10].split(",")[-1] == "1:4"
    assert lines[1 + 3].split(",")[-1] == ""
    doc = json.loads((tmp_path / "result.json").read_text(), parse_constant=lambda c: pytest.fail(f"non-JSON {c}"))
    assert doc["method"] == "fixed-lag" and doc["bodies"] == ["wand", "box"]


def test_result_tum_files_hold_the_estimated_frames(tmp_path: Path) -> None:
    rng = np.random.default_rng(23)
    take = make_take(rng)
    res = make_result(rng, take)
    write_result(res, tmp_path, take)
    track = res.tracks["wand"]
    text = (tmp_path / "wand.tum").read_text().splitlines()
    assert text[0] == TUM_HEADER
    assert all(len(line.split(" ")) == 8 for line in text[1:])  # evo: 8 space-separated columns
    times, poses = read_tum(tmp_path / "wand.tum")
    valid = track.status != "failed"
    assert times.shape == (valid.sum(),)
    assert np.allclose(times, track.time[valid], rtol=0, atol=5e-10)  # %.9f
    assert np.array_equal(poses, np.hstack([track.position, track.quat])[valid])
    rt_times, rt = read_tum(tmp_path / "wand.realtime.tum")
    assert rt.shape == (22, 7)
    assert np.array_equal(rt[:, :3], track.extra["realtime_position"][3:25])


def test_result_without_seconds_and_with_empty_track(tmp_path: Path) -> None:
    take = make_take(np.random.default_rng(24))
    res = TrackResult("baseline", {"wand": BodyTrack.empty("wand", take.frame_times)})
    write_result(res, tmp_path, take)
    assert json.loads((tmp_path / "result.json").read_text())["seconds"] is None
    back, *_ = read_result(tmp_path)
    assert np.isnan(back.seconds) and back.info == {}
    assert_same_track(res.tracks["wand"], back.tracks["wand"])
    assert read_tum(tmp_path / "wand.tum")[1].shape == (0, 7)


def test_write_result_rejects_inconsistent_tracks(tmp_path: Path) -> None:
    rng = np.random.default_rng(25)
    take = make_take(rng)
    res = make_result(rng, take)
    res.tracks["box"].flagged.append((F, 3, 4))
    with pytest.raises(ValueError, match="flagged plane in frame 30"):
        write_result(res, tmp_path, take)
    res = make_result(rng, take)
    res.tracks["box"].status[4] = "lost"
    with pytest.raises(ValueError, match="unknown status 'lost'"):
        write_result(res, tmp_path, take)


@pytest.mark.parametrize(
    ("row", "fragment"),
    [
        (lambda f: f[:9] + ["lost"] + f[10:], "unknown status 'lost'"),
        (lambda f: ["7"] + f[1:], "frame must be 4"),
        (lambda f: f[:2] + ["x"] + f[3:], "tx must be a number"),
        (lambda f: f[:10] + ["2.5"] + f[11:], "planes_used must be an integer"),
        (lambda f: f[:-1] + ["3-7"], "camera:marker"),
        (lambda f: f[:-2], "expected 21 columns"),
        (lambda f: f[:2] + ["nan"] + f[3:], "must be finite"),
    ],
)
def test_malformed_result_csv(tmp_path: Path, row, fragment: str) -> None:
    rng = np.random.default_rng(26)
    take = make_take(rng)
    write_result(make_result(rng, take), tmp_path, take)
    lines = (tmp_path / "wand.csv").read_text().splitlines()
    lines[5] = ",".join(row(lines[5].split(",")))  # frame 4, line 6
    (tmp_path / "wand.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(TakeFormatError) as err:
        read_result(tmp_path)
    assert (err.value.display, err.value.line) == ("wand.csv", 6), str(err.value)
    assert fragment in err.value.message, str(err.value)


def test_malformed_result_json(tmp_path: Path) -> None:
    rng = np.random.default_rng(27)
    take = make_take(rng)
    write_result(make_result(rng, take), tmp_path, take)
    (tmp_path / "result.json").write_text('{\n  "method": "x",\n  "bodies": [\n}\n')
    with pytest.raises(TakeFormatError) as err:
        read_result(tmp_path)
    assert err.value.display == "result.json" and err.value.line == 4
    (tmp_path / "result.json").unlink()
    with pytest.raises(TakeFormatError, match="result.json: file not found"):
        read_result(tmp_path)


# ----------------------------------------------------------------------------------------------
# TUM files
# ----------------------------------------------------------------------------------------------


def test_tum_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(28)
    times = 1e9 + np.cumsum(rng.uniform(0.001, 0.01, 50))  # epoch-like times keep nanoseconds
    q = rng.normal(size=(50, 4))
    poses = np.hstack([rng.normal(size=(50, 3)) * 5.0, q / np.linalg.norm(q, axis=1, keepdims=True)])
    write_tum(tmp_path / "sub" / "a.tum", times, poses)
    t, p = read_tum(tmp_path / "sub" / "a.tum")
    assert np.array_equal(p, poses)  # pose values repr-exact
    assert np.allclose(t, times, rtol=0, atol=1e-6)  # %.9f of 1e9 s: rounding at ~1e-7 s
    with pytest.raises(ValueError, match="non-finite"):
        write_tum(tmp_path / "b.tum", times[:1], np.full((1, 7), np.nan))


@pytest.mark.parametrize(
    ("text", "line", "fragment"),
    [
        ("# header\n\n1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0 1\n", 4, "expected 8"),
        ("1.0 0 0 0 0 0 0 1\n1.0 0 0 0 0 0 0 1\n", 2, "does not increase"),
        ("1.0 0 0 0 0 0 0 1 # ok\n2.0 0 0 0 0 0 0.5 0.5\n", 2, "quaternion norm"),
        ("1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0 0 1,\n", 2, "not a number"),
        ("1.0 0 0 inf 0 0 0 1\n", 1, "non-finite"),
    ],
)
def test_tum_errors_name_the_line(tmp_path: Path, text: str, line: int, fragment: str) -> None:
    (tmp_path / "x.tum").write_text(text)
    with pytest.raises(TakeFormatError) as err:
        read_tum(tmp_path / "x.tum")
    assert err.value.line == line and fragment in err.value.message, str(err.value)
    assert str(err.value).startswith(f"{tmp_path / 'x.tum'}:{line}: ")


def test_tum_missing_and_empty(tmp_path: Path) -> None:
    with pytest.raises(TakeFormatError, match="file not found"):
        read_tum(tmp_path / "none.tum")
    (tmp_path / "e.tum").write_text("# nothing yet\n")
    t, p = read_tum(tmp_path / "e.tum")
    assert t.shape == (0,) and p.shape == (0, 7)
