"""Take folder format: bit-identical round trips, the three CSV parsers, and one clear error per malformed file."""

from __future__ import annotations

import decimal
import pickle
from pathlib import Path

import numpy as np
import pytest

from graphmocap.core.model import LinearCamera, Observations, Rig, RigidBody, Take
from graphmocap.core.readings import planes_from_readings
from graphmocap.io.errors import TakeFormatError
from graphmocap.io.fast_csv import CsvParser
from graphmocap.io.take_io import PLANE_SIGMA_COLUMNS, read_take, read_take_with_readings, write_take

RATE = 200.0
N_FRAMES = 40
OBS_FIELDS = ("frame", "time", "camera", "marker", "normal", "offset", "sigma")

try:
    import numba  # noqa: F401

    HAVE_NUMBA = True
except ImportError:
    HAVE_NUMBA = False

ENGINES = ["numpy", "python", pytest.param("numba", marks=pytest.mark.skipif(not HAVE_NUMBA, reason="numba missing"))]


def make_take(rng: np.random.Generator, *, rig: bool = True, nominal=None) -> tuple[Take, np.ndarray]:
    """A small take built in code: 2 bodies, 4 cameras, planes derived from random readings."""
    bodies = (
        RigidBody("wand", np.array([3, 1, 2]), rng.normal(size=(3, 3)) * 0.1),  # IDs deliberately unsorted
        RigidBody("box", np.array([10, 11, 12, 13]), rng.normal(size=(4, 3)) * 0.1),
    )
    cams = []
    for i in range(4):
        q = rng.normal(size=4)
        cams.append(
            LinearCamera(i + 1, rng.normal(size=3) * 3.0, q / np.linalg.norm(q), 1000.0 + i, 512.0, 1024, 0.3, 8.0)
        )
    the_rig = Rig(tuple(cams))
    n = 300
    frame = np.sort(rng.choice(np.arange(N_FRAMES - 5), n))  # the last frames have no rows
    frame[frame == 7] = 8  # frame 7 has no rows either
    frame.sort()
    time = frame / RATE + 1e-4
    camera = rng.choice(the_rig.ids, n)
    marker = rng.choice(np.array([1, 2, 3, 10, 11, 12, 13]), n)
    u = rng.uniform(0.0, 1024.0, n)
    normal, offset, sigma = planes_from_readings(the_rig, camera, u, nominal)
    obs = Observations(frame, time, camera, marker, normal, offset, sigma)
    truth = np.full((N_FRAMES, 7), np.nan)
    q = rng.normal(size=(30, 4))
    truth[3:33, :3] = rng.normal(size=(30, 3))
    truth[3:33, 3:] = q / np.linalg.norm(q, axis=1, keepdims=True)
    meta = {"scenario": "unit-test", "seed": 7, "wrong_ids": [[1, 2, 3]], "noise": {"px": 0.3}}
    take = Take(RATE, N_FRAMES, 0.25, bodies, obs, the_rig if rig else None, {"wand": truth}, meta)
    return take, u


def assert_same_take(a: Take, b: Take) -> None:
    assert (a.rate_hz, a.n_frames, a.start_time) == (b.rate_hz, b.n_frames, b.start_time)
    assert a.meta == b.meta
    assert [x.name for x in a.bodies] == [x.name for x in b.bodies]
    for x, y in zip(a.bodies, b.bodies, strict=True):
        assert np.array_equal(x.marker_ids, y.marker_ids)
        assert np.array_equal(x.points, y.points)
    for f in OBS_FIELDS:
        assert np.array_equal(getattr(a.observations, f), getattr(b.observations, f), equal_nan=True), f
    assert (a.rig is None) == (b.rig is None)
    if a.rig is not None:
        for c, d in zip(a.rig.cameras, b.rig.cameras, strict=True):
            assert c.id == d.id
            assert np.array_equal(c.position, d.position)
            assert np.array_equal(c.rotation, d.rotation)
            assert (c.focal_length_px, c.principal_point_px, c.pixels, c.noise_px, c.max_range_m) == (
                d.focal_length_px,
                d.principal_point_px,
                d.pixels,
                d.noise_px,
                d.max_range_m,
            )
    assert a.truth.keys() == b.truth.keys()
    for k in a.truth:
        assert np.array_equal(a.truth[k], b.truth[k], equal_nan=True)


# ----------------------------------------------------------------------------------------------
# round trips
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("engine", ENGINES)
def test_planes_round_trip_is_bit_identical(tmp_path: Path, engine: str) -> None:
    take, _ = make_take(np.random.default_rng(1))
    write_take(take, tmp_path / "t")
    header = (tmp_path / "t" / "observations.csv").read_text().splitlines()[0]
    assert header == ",".join(PLANE_SIGMA_COLUMNS)
    back, readings = read_take_with_readings(tmp_path / "t", engine=engine)
    assert readings is None
    assert_same_take(take, back)


@pytest.mark.parametrize("engine", ENGINES)
def test_readings_round_trip_is_bit_identical(tmp_path: Path, engine: str) -> None:
    nominal = {1: 2.5, 3: 4.0}  # cameras 2 and 4 use the 3.0 m default
    take, u = make_take(np.random.default_rng(2), nominal=nominal)
    write_take(take, tmp_path / "t", readings=u, nominal_range_m=nominal)
    assert (tmp_path / "t" / "observations.csv").read_text().splitlines()[0] == "frame,time,camera,marker,u"
    back, u_back = read_take_with_readings(tmp_path / "t", engine=engine)
    assert np.array_equal(u_back, u)
    assert_same_take(take, back)
    cam1 = take.rig.camera(1)
    rows = back.observations.camera == 1
    assert np.all(back.observations.sigma[rows] == cam1.noise_px / cam1.focal_length_px * 2.5)


def test_planes_without_rig_and_rewrite_removes_stale_files(tmp_path: Path) -> None:
    take, _ = make_take(np.random.default_rng(3))
    write_take(take, tmp_path)
    assert (tmp_path / "rig.yaml").exists() and (tmp_path / "truth" / "wand.tum").exists()
    bare = Take(take.rate_hz, take.n_frames, take.start_time, take.bodies, take.observations, None, {}, {})
    write_take(bare, tmp_path)
    assert not (tmp_path / "rig.yaml").exists()
    assert not (tmp_path / "truth" / "wand.tum").exists()
    assert_same_take(bare, read_take(tmp_path))


def test_frames_default_and_frames_without_rows(tmp_path: Path) -> None:
    take, _ = make_take(np.random.default_rng(4))
    write_take(take, tmp_path)
    back = read_take(tmp_path)
    assert back.n_frames == N_FRAMES  # from take.yaml, although the last 5 frames have no rows
    bounds = back.observations.frame_bounds(N_FRAMES)
    assert bounds[7] == bounds[8]  # frame 7 is a frame without rows
    assert bounds[N_FRAMES - 5] == bounds[N_FRAMES] == len(back.observations)
    (tmp_path / "take.yaml").write_text("rate_hz: 100\n")
    (tmp_path / "truth" / "wand.tum").unlink()
    back = read_take(tmp_path)
    assert back.n_frames == int(take.observations.frame[-1]) + 1
    assert back.start_time == 0.0 and back.rate_hz == 100.0 and back.meta == {}


def test_header_only_csv_is_a_take_without_planes(tmp_path: Path) -> None:
    take, _ = make_take(np.random.default_rng(5))
    write_take(take, tmp_path)
    (tmp_path / "observations.csv").write_text("frame,time,camera,marker,nx,ny,nz,d\n")
    back = read_take(tmp_path)
    assert len(back.observations) == 0 and back.n_frames == N_FRAMES


def test_truth_is_aligned_to_the_nearest_frame(tmp_path: Path) -> None:
    take, _ = make_take(np.random.default_rng(6))
    write_take(take, tmp_path)
    t0 = take.start_time
    lines = [
        "# hand-written truth",
        "",
        f"{t0 + 2 / RATE + 0.2 / RATE:.9f} 1 2 3 0 0 0 1",  # 0.2 frame periods late: frame 2
        f"{t0 + 5 / RATE - 0.24 / RATE:.9f} 4 5 6 0 0 1 0  # trailing comment",  # frame 5
    ]
    (tmp_path / "truth" / "wand.tum").write_text("\n".join(lines) + "\n")
    truth = read_take(tmp_path).truth["wand"]
    assert truth.shape == (N_FRAMES, 7)
    assert np.array_equal(truth[2], [1, 2, 3, 0, 0, 0, 1]) and np.array_equal(truth[5], [4, 5, 6, 0, 0, 1, 0])
    assert np.isnan(np.delete(truth, [2, 5], axis=0)).all()


def test_non_unit_normals_are_normalised_with_their_offset(tmp_path: Path) -> None:
    take, _ = make_take(np.random.default_rng(7))
    write_take(take, tmp_path)
    text = (
        "frame,time,camera,marker,nx,ny,nz,d\n0,0.25,1,1,2,0,0,4\n0,0.25,2,2,0,0.6,0.8,1.5\n1,0.255,3,3,0,3e-3,0,0.3\n"
    )
    (tmp_path / "observations.csv").write_text(text)
    obs = read_take(tmp_path).observations
    assert np.array_equal(obs.normal, [[1, 0, 0], [0, 0.6, 0.8], [0, 1, 0]])
    assert np.allclose(obs.offset, [2.0, 1.5, 100.0], rtol=1e-15, atol=0)
    assert obs.offset[1] == 1.5  # unit to rounding already: kept bit-exact
    assert np.isnan(obs.sigma).all()


@pytest.mark.parametrize("engine", ENGINES)
def test_unusual_but_valid_csv(tmp_path: Path, engine: str) -> None:
    """Spaces, CRLF, exponents, signs, nan sigma, -0.0: every parser accepts it and agrees with float()."""
    take, _ = make_take(np.random.default_rng(8))
    write_take(take, tmp_path)
    rows = [
        "0,0.25,1,1,1,0,0,-0.0,nan",
        " 0 , 0.25 ,2,2, 0.6,0.8,0,1.5e-3,0",
        "1,2.55E-1,+3,3,-1.,0,0,.5,NaN",
        "1,0.255,4,10,0,1,0,12345678901234567890.5,1e-5",  # > 18 digits: Python float decides
        "2,0.26,4,11,0,1,0,1.7976931348623157e308,4.9406564584124654e-324",
        "3,0.265,1,12,0,0,1,0.10000000000000000555,Infinity",
    ]
    text = "frame,time,camera,marker,nx,ny,nz,d,sigma\r\n" + "\r\n".join(rows) + "\r\n\r\n"
    (tmp_path / "observations.csv").write_bytes(text.encode())
    # the last row's infinite sigma is an error; check that first, then drop the row
    with pytest.raises(TakeFormatError) as err:
        read_take(tmp_path, engine=engine)
    assert (err.value.display, err.value.line) == ("observations.csv", 7)
    text = "frame,time,camera,marker,nx,ny,nz,d,sigma\r\n" + "\r\n".join(rows[:-1]) + "\r\n\r\n"
    (tmp_path / "observations.csv").write_bytes(text.encode())
    obs = read_take(tmp_path, engine=engine).observations
    ref = [[float(x) for x in r.split(",")] for r in rows[:-1]]
    assert np.array_equal(obs.frame, [0, 0, 1, 1, 2])
    assert np.array_equal(obs.camera, [1, 2, 3, 4, 4])
    assert np.array_equal(obs.time, [r[1] for r in ref])
    assert np.array_equal(obs.offset, [r[7] for r in ref])
    assert np.array_equal(obs.sigma, [r[8] for r in ref], equal_nan=True)
    assert np.signbit(obs.offset[0])  # -0.0 kept
    assert np.array_equal(obs.normal[2], [-1.0, 0.0, 0.0])


@pytest.mark.crossimpl
@pytest.mark.skipif(not HAVE_NUMBA, reason="numba missing")
def test_numba_float_conversion_is_exact() -> None:
    """The compiled decimal → double conversion equals Python's float() bit for bit, also near ties."""
    rng = np.random.default_rng(9)
    x = np.concatenate(
        [
            rng.normal(size=20000),
            np.exp(rng.uniform(-60.0, 60.0, 20000)) * rng.choice([-1.0, 1.0], 20000),
            rng.uniform(-1.0, 1.0, 5000).round(6),
            np.nextafter(1.0, [0.0, 2.0]),
            [0.0, -0.0, 5e-324, 2.2250738585072014e-308, 1.7976931348623157e308, 9007199254740993.0, 1e23],
        ]
    )
    tokens = [repr(v) for v in x.tolist()] + [f"{v:.17g}" for v in x.tolist()] + [f"{v:.15e}" for v in x.tolist()]
    decimal.getcontext().prec = 60
    for v in x[:4000].tolist():  # decimals right next to the midpoint between two doubles
        w = float(np.nextafter(v, np.inf))
        mid = (decimal.Decimal(v) + decimal.Decimal(w)) / 2
        tokens += [format(mid, ".16e"), format(mid, ".17e"), format(mid.next_plus(), ".17e")]
    data = ("\n".join(tokens)).encode()
    csv = CsvParser(Path("x.csv"), "x.csv", ("value",))
    table = csv.parse(data, 0, len(data), "numba")
    assert table.error is None
    ref = np.array([float(t) for t in tokens])
    # two implementations, yet exact by definition: IEEE decimal → double is correctly rounded (one answer)
    assert np.array_equal(table.floats[:, 0].view(np.int64), ref.view(np.int64))


@pytest.mark.crossimpl
def test_engines_agree_on_a_written_take(tmp_path: Path) -> None:
    take, _ = make_take(np.random.default_rng(10))
    write_take(take, tmp_path)
    a = read_take(tmp_path, engine="numpy").observations
    b = read_take(tmp_path, engine="python").observations
    for f in OBS_FIELDS:  # two parsers, exact by definition (correctly rounded decimal → double)
        assert np.array_equal(getattr(a, f), getattr(b, f), equal_nan=True)


def test_write_take_rejects_readings_that_do_not_match(tmp_path: Path) -> None:
    take, u = make_take(np.random.default_rng(11))
    with pytest.raises(ValueError, match="do not reproduce"):
        write_take(take, tmp_path, readings=u[::-1].copy())
    with pytest.raises(ValueError, match="readings for"):
        write_take(take, tmp_path, readings=u[:-1])
    bare = Take(take.rate_hz, take.n_frames, take.start_time, take.bodies, take.observations)
    with pytest.raises(ValueError, match="need take.rig"):
        write_take(bare, tmp_path, readings=u)


# ----------------------------------------------------------------------------------------------
# malformed files: one TakeFormatError naming file and line
# ----------------------------------------------------------------------------------------------

PLANES_HEADER = "frame,time,camera,marker,nx,ny,nz,d"
GOOD_ROW = "0,0.25,1,1,1,0,0,0.5"


def csv_rows(*rows: str, header: str = PLANES_HEADER, end: str = "\n") -> str:
    return header + "\n" + "\n".join(rows) + end


# (file, new text, expected line, message fragment)
CSV_CASES = {
    "bad header": (csv_rows(GOOD_ROW, header="frame,time,cam,marker,nx,ny,nz,d"), 1, "bad header"),
    "empty file": ("", 1, "empty file"),
    "blank file": ("  \n\n", 1, "empty file"),
    "too many columns": (csv_rows(GOOD_ROW, GOOD_ROW + ",1,2", GOOD_ROW), 3, "expected 8 columns"),
    "too few columns": (csv_rows(GOOD_ROW, "0,0.25,1,1,1,0,0", GOOD_ROW), 3, "got 7"),
    "truncated last line": (csv_rows(GOOD_ROW, GOOD_ROW, "0,0.25,1,1,1,0", end=""), 4, "truncated last line"),
    "empty line inside": (csv_rows(GOOD_ROW, "", GOOD_ROW), 3, "empty line"),
    "non-integer frame": (csv_rows(GOOD_ROW, "1.5,0.26,1,1,1,0,0,0.5"), 3, "frame must be an integer"),
    "frame written as float": (csv_rows(GOOD_ROW, "1.0,0.26,1,1,1,0,0,0.5"), 3, "frame must be an integer"),
    "non-integer camera": (csv_rows(GOOD_ROW, GOOD_ROW, "0,0.25,a,1,1,0,0,0.5"), 4, "camera must be an integer"),
    "non-integer marker": (csv_rows("0,0.25,1,1e3,1,0,0,0.5"), 2, "marker must be an integer"),
    "not a number": (csv_rows(GOOD_ROW, "0,0.25,1,1,1,zero,0,0.5"), 3, "ny must be a number"),
    "empty field": (csv_rows(GOOD_ROW, "0,0.25,1,1,1,0,,0.5"), 3, "nz must be a number"),
    "underscore number": (csv_rows(GOOD_ROW, "0,0.25,1,1,1,0,0,1_0"), 3, "d must be a number"),
    "infinite offset": (csv_rows(GOOD_ROW, "0,0.25,1,1,1,0,0,inf"), 3, "non-finite plane value"),
    "nan normal": (csv_rows(GOOD_ROW, GOOD_ROW, "0,0.25,1,1,nan,0,0,0.5"), 4, "non-finite plane value"),
    "nan time": (csv_rows(GOOD_ROW, "0,nan,1,1,1,0,0,0.5"), 3, "non-finite time"),
    "zero normal": (csv_rows(GOOD_ROW, "0,0.25,1,1,0,1e-10,0,0.5"), 3, "zero plane normal"),
    "unknown marker": (csv_rows(GOOD_ROW, "0,0.25,1,99,1,0,0,0.5"), 3, "unknown marker 99"),
    "negative frame": (csv_rows("-1,0.25,1,1,1,0,0,0.5", GOOD_ROW), 2, "negative frame -1"),
    "frame beyond frames": (csv_rows(GOOD_ROW, f"{N_FRAMES},0.5,1,1,1,0,0,0.5"), 3, f"frame {N_FRAMES} >= frames"),
    "frame backwards": (
        csv_rows("2,0.25,1,1,1,0,0,0.5", "3,0.26,1,1,1,0,0,0.5", "1,0.27,1,1,1,0,0,0.5"),
        4,
        "frame goes backwards",
    ),
    "time backwards": (csv_rows("2,0.26,1,1,1,0,0,0.5", "2,0.25,1,1,1,0,0,0.5"), 3, "time goes backwards"),
    "negative sigma": (
        csv_rows("0,0.25,1,1,1,0,0,0.5,-1e-3", header=PLANES_HEADER + ",sigma"),
        2,
        "sigma must be >= 0",
    ),
    "earliest error wins": (csv_rows(GOOD_ROW, "0,0.25,1,99,1,0,0,0.5", "x"), 3, "unknown marker 99"),
    "syntax before semantics": (csv_rows(GOOD_ROW, "x", "0,0.25,1,99,1,0,0,0.5"), 3, "expected 8 columns"),
    "bad reading": (csv_rows("0,0.25,1,1,12a", header="frame,time,camera,marker,u"), 2, "u must be a number"),
    "non-finite reading": (
        csv_rows("0,0.25,1,1,100", "0,0.25,1,1,-inf", header="frame,time,camera,marker,u"),
        3,
        "non-finite reading",
    ),  # noqa: E501
}


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("case", list(CSV_CASES))
def test_malformed_observations(tmp_path: Path, case: str, engine: str) -> None:
    take, _ = make_take(np.random.default_rng(12))
    write_take(take, tmp_path)
    text, line, fragment = CSV_CASES[case]
    (tmp_path / "observations.csv").write_text(text)
    with pytest.raises(TakeFormatError) as err:
        read_take(tmp_path, engine=engine)
    e = err.value
    assert (e.display, e.line) == ("observations.csv", line), str(e)
    assert fragment in e.message, str(e)
    assert e.path == tmp_path / "observations.csv"


def test_error_text_names_file_and_line(tmp_path: Path) -> None:
    take, _ = make_take(np.random.default_rng(13))
    write_take(take, tmp_path)
    rows = [GOOD_ROW] * 15 + ["0,0.25,9,1,1,0,0,0.5"]  # line 17: camera 9 is not in the rig
    (tmp_path / "observations.csv").write_text(csv_rows(*rows))
    with pytest.raises(TakeFormatError) as err:
        read_take(tmp_path)
    assert str(err.value) == "observations.csv:17: unknown camera 9"
    again = pickle.loads(pickle.dumps(err.value))
    assert (str(again), again.line, again.display) == (str(err.value), 17, "observations.csv")


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba missing")
def test_numba_resumes_line_by_line_at_the_first_unusual_row(tmp_path: Path) -> None:
    take, _ = make_take(np.random.default_rng(14))
    write_take(take, tmp_path)
    # the compiled parser stops at the first row with a blank; the line-by-line pass accepts those and
    # names the 9-column row
    rows = [GOOD_ROW] * 3000 + ["0,0.25,1,1,1,0, 0,0.5"] * 5 + ["0,0.25,1,1,1,0,0,0.5,7"] + [GOOD_ROW] * 10
    (tmp_path / "observations.csv").write_text(csv_rows(*rows))
    with pytest.raises(TakeFormatError) as err:
        read_take(tmp_path, engine="numba")
    assert err.value.line == 3000 + 5 + 2 and "expected 8 columns" in err.value.message
    (tmp_path / "observations.csv").write_text(csv_rows(*rows[:3005]))
    assert len(read_take(tmp_path, engine="numba").observations) == 3005


def _replace(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text, (old, text)
    path.write_text(text.replace(old, new, 1))


def test_readings_need_a_rig(tmp_path: Path) -> None:
    take, u = make_take(np.random.default_rng(15))
    write_take(take, tmp_path, readings=u)
    (tmp_path / "rig.yaml").unlink()
    with pytest.raises(TakeFormatError) as err:
        read_take(tmp_path)
    assert (err.value.display, err.value.line) == ("observations.csv", 1) and "rig.yaml" in err.value.message


YAML_CASES = {
    # name: (file, new text, line, fragment)
    "take bad yaml": ("take.yaml", "rate_hz: 200\nframes: [1, 2\n", 3, "invalid YAML"),
    "take not a mapping": ("take.yaml", "- 1\n- 2\n", 1, "expected a mapping"),
    "take empty": ("take.yaml", "", None, "empty file"),
    "take missing rate": ("take.yaml", "frames: 40\nstart_time: 0\n", 1, "missing key 'rate_hz'"),
    "take negative rate": ("take.yaml", "frames: 40\nrate_hz: -200\n", 2, "rate_hz must be > 0"),
    "take rate text": ("take.yaml", "rate_hz: fast\n", 1, "rate_hz must be a number"),
    "take frames float": ("take.yaml", "rate_hz: 200\nframes: 40.0\n", 2, "frames must be an integer"),
    "take negative frames": ("take.yaml", "rate_hz: 200\nframes: -1\n", 2, "frames must be >= 0"),
    "take unknown key": ("take.yaml", "rate_hz: 200\nfps: 200\n", 2, "unknown key 'fps'"),
    "take duplicate key": ("take.yaml", "rate_hz: 200\nrate_hz: 100\n", 2, "duplicate key"),
    "take nan start": ("take.yaml", "rate_hz: 200\nstart_time: .nan\n", 2, "must be finite"),
    "take meta list": ("take.yaml", "rate_hz: 200\nmeta: [1]\n", 2, "meta must be a mapping"),
    "bodies missing key": ("bodies.yaml", "bodies:\n- name: a\n", 2, "missing key 'markers'"),
    "bodies dup marker": (
        "bodies.yaml",
        "bodies:\n- name: a\n  markers:\n    1: [0, 0, 0]\n    2: [1, 0, 0]\n    3: [0, 1, 0]\n"
        "- name: b\n  markers:\n    4: [0, 0, 0]\n    2: [1, 0, 0]\n    5: [0, 1, 0]\n",
        10,
        "marker ID 2 already used by body 'a' (line 5)",
    ),
    "bodies too few markers": (
        "bodies.yaml",
        "bodies:\n- name: a\n  markers:\n    1: [0, 0, 0]\n    2: [1, 0, 0]\n",
        2,
        "at least 3",
    ),
    "bodies short point": (
        "bodies.yaml",
        "bodies:\n- name: a\n  markers:\n    1: [0, 0, 0]\n    2: [1, 0]\n    3: [0, 1, 0]\n",
        5,
        "must be [x, y, z]",
    ),
    "bodies nan coordinate": (
        "bodies.yaml",
        "bodies:\n- name: a\n  markers:\n    1: [0, 0, 0]\n    2: [1, 0, 0]\n    3:\n    - 0\n    - .nan\n    - 0\n",
        8,
        "must be finite",
    ),
    "bodies text id": (
        "bodies.yaml",
        "bodies:\n- name: a\n  markers:\n    x: [0, 0, 0]\n    2: [1, 0, 0]\n    3: [0, 1, 0]\n",
        4,
        "marker ID must be an integer",
    ),
    "bodies dup name": (
        "bodies.yaml",
        "bodies:\n- name: a\n  markers: {1: [0,0,0], 2: [1,0,0], 3: [0,1,0]}\n"
        "- name: a\n  markers: {4: [0,0,0], 5: [1,0,0], 6: [0,1,0]}\n",
        4,
        "duplicate body name",
    ),
    "bodies path name": (
        "bodies.yaml",
        "bodies:\n- name: ../a\n  markers: {1: [0,0,0], 2: [1,0,0], 3: [0,1,0]}\n",
        2,
        "file name",
    ),
    "rig missing focal": (
        "rig.yaml",
        "cameras:\n- id: 1\n  position: [0, 0, 0]\n  rotation: [0, 0, 0, 1]\n  principal_point_px: 512\n  pixels: 1024\n",
        2,
        "missing key 'focal_length_px'",
    ),
    "rig bad rotation": (
        "rig.yaml",
        "cameras:\n- id: 1\n  position: [0, 0, 0]\n  rotation: [0, 0, 1]\n  focal_length_px: 1000\n"
        "  principal_point_px: 512\n  pixels: 1024\n",
        4,
        "rotation must be [qx, qy, qz, qw]",
    ),
    "rig zero quaternion": (
        "rig.yaml",
        "cameras:\n- id: 1\n  position: [0, 0, 0]\n  rotation: [0, 0, 0, 0]\n  focal_length_px: 1000\n"
        "  principal_point_px: 512\n  pixels: 1024\n",
        4,
        "norm 0",
    ),
    "rig dup camera": (
        "rig.yaml",
        "cameras:\n- {id: 1, position: [0,0,0], rotation: [0,0,0,1], focal_length_px: 1e3, principal_point_px: 5,"
        " pixels: 10}\n- {id: 1, position: [0,0,0], rotation: [0,0,0,1], focal_length_px: 1e3, principal_point_px: 5,"
        " pixels: 10}\n",
        3,
        "duplicate camera id 1",
    ),
    "rig negative focal": (
        "rig.yaml",
        "cameras:\n- id: 1\n  position: [0, 0, 0]\n  rotation: [0, 0, 0, 1]\n  focal_length_px: -1000\n"
        "  principal_point_px: 512\n  pixels: 1024\n",
        5,
        "focal_length_px must be > 0",
    ),
}


@pytest.mark.parametrize("case", list(YAML_CASES))
def test_malformed_yaml(tmp_path: Path, case: str) -> None:
    take, _ = make_take(np.random.default_rng(16))
    write_take(take, tmp_path)
    name, text, line, fragment = YAML_CASES[case]
    (tmp_path / name).write_text(text)
    with pytest.raises(TakeFormatError) as err:
        read_take(tmp_path)
    e = err.value
    assert (e.display, e.line) == (name, line), str(e)
    assert fragment in e.message, str(e)


@pytest.mark.parametrize("name", ["take.yaml", "bodies.yaml", "observations.csv"])
def test_missing_file(tmp_path: Path, name: str) -> None:
    take, _ = make_take(np.random.default_rng(17))
    write_take(take, tmp_path)
    (tmp_path / name).unlink()
    with pytest.raises(TakeFormatError) as err:
        read_take(tmp_path)
    assert str(err.value) == f"{name}: file not found"


def test_missing_folder(tmp_path: Path) -> None:
    with pytest.raises(TakeFormatError, match="take folder not found"):
        read_take(tmp_path / "nowhere")


TRUTH_CASES = {
    "wrong column count": ("# c\n\n0.25 1 2 3 0 0 0 1\n0.255 1 2 3 0 0 1\n", 4, "expected 8"),
    "not a number": ("0.25 1 2 3 0 0 0 1\n0.255 1 2 x 0 0 0 1\n", 2, "not a number"),
    "no matching frame": ("# c\n0.25 1 2 3 0 0 0 1\n0.2525 1 2 3 0 0 0 1\n", 3, "matches no frame"),
    "before the take": ("0.2 1 2 3 0 0 0 1\n", 1, "matches no frame"),
    "after the take": (f"{0.25 + N_FRAMES / RATE:.9f} 1 2 3 0 0 0 1\n", 1, "matches no frame"),
    "time not increasing": ("0.26 1 2 3 0 0 0 1\n0.255 1 2 3 0 0 0 1\n", 2, "does not increase"),
    "same frame twice": ("0.25 1 2 3 0 0 0 1\n0.2501 1 2 3 0 0 0 1\n", 2, "second pose for frame 0"),
    "bad quaternion": ("0.25 1 2 3 0 0 0 1\n\n0.255 1 2 3 0 0 0 2\n", 3, "quaternion norm"),
    "nan pose": ("0.25 1 2 3 0 0 0 1\n0.255 nan 2 3 0 0 0 1\n", 2, "non-finite"),
}


@pytest.mark.parametrize("case", list(TRUTH_CASES))
def test_malformed_truth(tmp_path: Path, case: str) -> None:
    take, _ = make_take(np.random.default_rng(18))
    write_take(take, tmp_path)
    text, line, fragment = TRUTH_CASES[case]
    (tmp_path / "truth" / "wand.tum").write_text(text)
    with pytest.raises(TakeFormatError) as err:
        read_take(tmp_path)
    e = err.value
    assert (e.display, e.line) == ("truth/wand.tum", line), str(e)
    assert fragment in e.message, str(e)


def test_truth_for_an_unknown_body(tmp_path: Path) -> None:
    take, _ = make_take(np.random.default_rng(19))
    write_take(take, tmp_path)
    (tmp_path / "truth" / "ghost.tum").write_text("0.25 1 2 3 0 0 0 1\n")
    with pytest.raises(TakeFormatError) as err:
        read_take(tmp_path)
    assert str(err.value) == "truth/ghost.tum: no body named 'ghost' in bodies.yaml"
