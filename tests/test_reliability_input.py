"""Input hardening: property-based tests of the take readers.

Every hostile take folder — random bytes, truncated files, wrong column counts, NaN/inf, huge values,
duplicated rows, unknown IDs, decreasing time, an empty take, a body with fewer than three markers,
marker IDs shared by two bodies — must end in exactly one of two ways:

* a valid load: a :class:`Take` whose every invariant holds (finite unit normals, finite offsets,
  frames in range, strictly increasing frame times, known IDs, ...), which every tracking method then
  processes without raising, one output row per frame;
* one :class:`TakeFormatError` naming the file (and the line, when the problem sits on one), whose text
  is one line, and that does not drag a chained numpy / yaml traceback along.

Any other exception fails the test. The three CSV parsers (numpy, python, numba) must agree on every
input: the same take or the same error text. Hypothesis runs derandomised, without an example database,
so the suite is deterministic.
"""

from __future__ import annotations

import functools
import math
import tempfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from hypothesis.control import currently_in_test_context

from graphmocap.core.geometry import quat_to_rotmat
from graphmocap.core.model import Take
from graphmocap.core.result import STATUSES
from graphmocap.io.errors import TakeFormatError
from graphmocap.io.take_io import read_take, write_take
from graphmocap.sim import document_rig, plate_6, rig_subset, simulate, tool_4
from graphmocap.tools.track import run_method

try:
    import numba  # noqa: F401

    ENGINES: tuple[str, ...] = ("numpy", "python", "numba")
except ImportError:  # pragma: no cover
    ENGINES = ("numpy", "python")

RATE_HZ = 100.0
N_FRAMES = 12
FILES = ("take.yaml", "bodies.yaml", "rig.yaml", "observations.csv", "truth/tool.tum", "truth/plate.tum")
PLANES_HEADER = b"frame,time,camera,marker,nx,ny,nz,d,sigma"
READINGS_HEADER = b"frame,time,camera,marker,u"

HYPO = settings(
    max_examples=80,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

# tokens a hostile or broken writer puts into a CSV field
HOSTILE_TOKENS = [
    "nan",
    "NaN",
    "-nan",
    "inf",
    "-inf",
    "Infinity",
    "1e309",
    "-1e309",
    "1e308",
    "-1.7976931348623157e308",
    "1e300",
    "1e200",
    "1e160",
    "-1e155",
    "1e-5",
    "1e-160",
    "4.9e-324",
    "1e-320",
    "-0",
    "0",
    "1",
    "-1",
    "999",
    "9223372036854775807",
    "9223372036854775808",
    "-9223372036854775809",
    "18446744073709551616",
    "1" * 400,
    "0." + "3" * 300,
    "",
    " ",
    "x",
    "0x1A",
    "1_0",
    "1e",
    ".",
    "-",
    "+",
    "\u0661\u0662",  # Arabic-Indic digits: float() would take them, the format does not
    "\t7",
    " 3 ",
    "\x00",
    "\u00e9",
]


# ----------------------------------------------------------------------------------------------
# the template take: 2 bodies, 4 cameras, 12 frames; one planes folder and one raw-readings folder
# ----------------------------------------------------------------------------------------------


@functools.cache
def template() -> dict[str, dict[str, bytes]]:
    """Bytes of every file of a small valid take, in the planes format and in the raw-readings format."""
    rig = rig_subset(document_rig(), 4)
    spec = {"rate_hz": RATE_HZ, "frames": N_FRAMES, "noise_px": 0.1, "seed": 4}
    take = simulate(spec, np.random.default_rng(4), rig=rig, bodies=[tool_4(), plate_6()])
    take = Take(take.rate_hz, take.n_frames, take.start_time, take.bodies, take.observations, take.rig, take.truth)
    out: dict[str, dict[str, bytes]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        write_take(take, tmp)
        out["planes"] = {f: (Path(tmp) / f).read_bytes() for f in FILES}
    # raw readings of the same markers: u of the true marker position in each row's camera
    obs = take.observations
    owner = {int(m): b for b in take.bodies for m in b.marker_ids}
    rows = [READINGS_HEADER.decode()]
    for i in range(len(obs)):
        body = owner[int(obs.marker[i])]
        pose = take.truth[body.name][obs.frame[i]]
        p = quat_to_rotmat(pose[3:]) @ body.points[body.index_of(obs.marker[i : i + 1])[0]] + pose[:3]  # p = R X + t
        u = float(take.rig.camera(int(obs.camera[i])).reading_of(p[None])[0][0])
        rows.append(f"{obs.frame[i]},{float(obs.time[i])!r},{obs.camera[i]},{obs.marker[i]},{u!r}")
    out["readings"] = dict(out["planes"])
    out["readings"]["observations.csv"] = ("\n".join(rows) + "\n").encode()
    return out


def write_folder(folder: Path, files: dict[str, bytes | None]) -> None:
    for name, data in files.items():
        if data is None:
            continue
        p = folder / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(data)


# ----------------------------------------------------------------------------------------------
# the oracle: a valid take or one clear TakeFormatError
# ----------------------------------------------------------------------------------------------


def check_error(
    e: TakeFormatError, folder: Path, files: dict[str, bytes | None], first_line_check: bool = False
) -> None:
    """One clear error: names a file of the folder, a line inside it, one line of text, no chained traceback."""
    assert isinstance(e, TakeFormatError)
    rel = Path(e.path).resolve().relative_to(folder.resolve()) if e.path != folder else Path(".")
    name = rel.as_posix()
    assert name == "." or name in files, f"error names {name!r}: {e}"
    text = str(e)
    assert "\n" not in text and len(text) < 400, repr(text)
    assert e.message.strip(), text
    if e.line is None:
        assert text == f"{e.display}: {e.message}"
    else:
        assert text == f"{e.display}:{e.line}: {e.message}"
        data = files.get(name) or b""
        lines = data.split(b"\n")
        assert 1 <= e.line <= len(lines), (text, len(lines))
        if first_line_check and name == "observations.csv":
            # the named line is the *first* bad one: without it and what follows, the file reads past
            # every earlier line (any remaining error names no earlier line of observations.csv)
            cut = dict(files, **{name: b"\n".join(lines[: e.line - 1]) + (b"\n" if e.line > 1 else b"")})
            with tempfile.TemporaryDirectory() as tmp:
                write_folder(Path(tmp), cut)
                try:
                    read_take(Path(tmp))
                except TakeFormatError as e2:
                    if Path(e2.path).name == name and e2.line is not None:
                        assert e2.line >= e.line, f"{text} but the lines before it already fail: {e2}"
    # a raw numpy / yaml exception chained underneath would print its traceback too
    assert e.__cause__ is None, f"{text} caused by {e.__cause__!r}"
    assert e.__context__ is None or e.__suppress_context__, f"{text} raised while handling {e.__context__!r}"


def check_take(take: Take) -> None:
    """Every invariant a tracking method relies on."""
    assert isinstance(take, Take)
    assert math.isfinite(take.rate_hz) and take.rate_hz > 0
    assert math.isfinite(take.start_time)
    assert 0 <= take.n_frames <= 10**7
    ft = take.frame_times
    assert np.all(np.isfinite(ft)) and np.all(np.diff(ft) > 0), "frame times must increase strictly"
    ids = []
    for b in take.bodies:
        assert b.n_markers >= 3
        assert np.all(np.isfinite(b.points))
        ids.extend(b.marker_ids.tolist())
    assert len(ids) == len(set(ids))
    o = take.observations
    n = len(o)
    for a in (o.frame, o.time, o.camera, o.marker, o.offset, o.sigma):
        assert a.shape == (n,)
    assert o.normal.shape == (n, 3)
    if n:
        assert o.frame.min() >= 0 and o.frame.max() < take.n_frames
        assert np.all(np.diff(o.frame) >= 0) and np.all(np.diff(o.time) >= 0)
    assert np.all(np.isfinite(o.time))
    assert np.all(np.isfinite(o.normal)) and np.all(np.isfinite(o.offset)), "non-finite plane in a valid take"
    assert np.all(np.abs(np.linalg.norm(o.normal, axis=1) - 1.0) < 1e-9), "normals must be unit"
    assert np.all(np.isnan(o.sigma) | ((o.sigma >= 0) & np.isfinite(o.sigma)))
    assert np.all(np.isin(o.marker, ids))
    if take.rig is not None:
        assert np.all(np.isin(o.camera, take.rig.ids))
    for name, arr in take.truth.items():
        assert name in {b.name for b in take.bodies}
        assert arr.shape == (take.n_frames, 7)


def load(folder: Path, files: dict[str, bytes | None], engine: str):
    """``("ok", take)`` or ``("error", text)``; anything else propagates and fails the test."""
    try:
        take = read_take(folder, engine=engine)
    except TakeFormatError as e:
        check_error(e, folder, files, first_line_check=engine == ENGINES[0])
        return "error", str(e)
    check_take(take)
    return "ok", take


def same_take(a: Take, b: Take) -> bool:
    oa, ob = a.observations, b.observations
    return (a.n_frames, a.rate_hz, a.start_time) == (b.n_frames, b.rate_hz, b.start_time) and all(
        np.array_equal(getattr(oa, f), getattr(ob, f), equal_nan=True)
        for f in ("frame", "time", "camera", "marker", "normal", "offset", "sigma")
    )


def load_all_engines(files: dict[str, bytes | None]):
    """Load with every CSV engine; they must agree. Returns the (common) outcome."""
    kind, value = _load_all_engines(files)
    if currently_in_test_context():  # hypothesis statistics: how many examples load
        event(f"load: {kind}")
    return kind, value


def _load_all_engines(files: dict[str, bytes | None]):
    outcomes = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        write_folder(folder, files)
        for engine in ENGINES:
            outcomes.append(load(folder, files, engine))
    kind, value = outcomes[0]
    for engine, (k, v) in zip(ENGINES[1:], outcomes[1:], strict=True):
        assert k == kind, f"{ENGINES[0]}: {kind} {value if kind == 'error' else ''} vs {engine}: {k} {v}"
        if kind == "error":
            assert v == value, f"{ENGINES[0]}: {value} vs {engine}: {v}"
        else:
            assert same_take(value, v), f"{ENGINES[0]} and {engine} load different takes"
    return kind, value


# ----------------------------------------------------------------------------------------------
# strategies: hostile versions of the template's files
# ----------------------------------------------------------------------------------------------


@st.composite
def csv_edits(draw, lines: list[bytes]) -> list[bytes]:
    """1-4 row-level edits of a CSV's lines (line 0 is the header)."""
    lines = list(lines)
    for _ in range(draw(st.integers(1, 4))):
        if len(lines) < 2:
            lines.append(lines[0] if lines else b"")
        i = draw(st.integers(1, len(lines) - 1))
        fields = lines[i].split(b",")
        op = draw(
            st.sampled_from(
                [
                    "token",
                    "token",
                    "token",
                    "drop_field",
                    "add_field",
                    "duplicate",
                    "swap",
                    "delete",
                    "blank",
                    "unknown_marker",
                    "other_marker",
                    "unknown_camera",
                    "time_back",
                    "frame_back",
                    "bytes",
                    "cut",
                ]
            )
        )
        if op == "token":
            j = draw(st.integers(0, len(fields) - 1))
            fields[j] = draw(st.sampled_from(HOSTILE_TOKENS)).encode()
            lines[i] = b",".join(fields)
        elif op == "drop_field":
            del fields[draw(st.integers(0, len(fields) - 1))]
            lines[i] = b",".join(fields)
        elif op == "add_field":
            lines[i] = lines[i] + b"," + draw(st.sampled_from(HOSTILE_TOKENS)).encode()
        elif op == "duplicate":
            lines.insert(i, lines[i])
        elif op == "swap":
            j = draw(st.integers(1, len(lines) - 1))
            lines[i], lines[j] = lines[j], lines[i]
        elif op == "delete":
            del lines[i]
        elif op == "blank":
            lines.insert(i, draw(st.sampled_from([b"", b" ", b"\r", b"\t"])))
        elif op in ("unknown_marker", "other_marker", "unknown_camera") and len(fields) > 3:
            if op == "unknown_marker":
                fields[3] = str(draw(st.sampled_from([0, 5, 7, 99, 100, 107, -1, 2**40]))).encode()
            elif op == "other_marker":  # a wrong but known ID (the other body's marker)
                fields[3] = str(draw(st.sampled_from([1, 2, 3, 4, 101, 103, 106]))).encode()
            else:
                fields[2] = str(draw(st.sampled_from([-1, 1, 2, 3, 41, 10**6]))).encode()
            lines[i] = b",".join(fields)
        elif op == "time_back" and len(fields) > 1:
            fields[1] = repr(draw(st.floats(-1.0, 0.2, allow_nan=False))).encode()
            lines[i] = b",".join(fields)
        elif op == "frame_back" and len(fields) > 0:
            fields[0] = str(draw(st.integers(-3, N_FRAMES + 2))).encode()
            lines[i] = b",".join(fields)
        elif op == "bytes":
            pos = draw(st.integers(0, len(lines[i])))
            lines[i] = lines[i][:pos] + draw(st.binary(min_size=1, max_size=6)) + lines[i][pos:]
        elif op == "cut":
            lines[i] = lines[i][: draw(st.integers(0, len(lines[i])))]
    return lines


@st.composite
def hostile_csv(draw, data: bytes) -> bytes:
    """A hostile observations.csv derived from a valid one."""
    kind = draw(st.sampled_from(["edits", "edits", "edits", "edits", "truncate", "random", "header+random", "empty"]))
    header = data.split(b"\n", 1)[0]
    if kind == "truncate":
        return data[: draw(st.integers(0, len(data) - 1))]
    if kind == "random":
        return draw(st.binary(max_size=600))
    if kind == "header+random":
        return header + b"\n" + draw(st.binary(max_size=400))
    if kind == "empty":
        return draw(st.sampled_from([b"", header, header + b"\n", b"\n\n", header + b"\r\n\r\n", b"\xef\xbb\xbf"]))
    lines = draw(csv_edits(data.rstrip(b"\n").split(b"\n")))
    eol = draw(st.sampled_from([b"\n", b"\n", b"\r\n"]))
    tail = draw(st.sampled_from([eol, eol, b"", eol + eol]))
    return eol.join(lines) + tail


FLOATS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e-300, 1e300, 1e-310, 1e20, -1e20, 100.0, 1e-9]),
)
SCALARS = st.one_of(FLOATS, st.integers(-(2**70), 2**70), st.text(max_size=6), st.none(), st.booleans())


@st.composite
def hostile_take_yaml(draw) -> bytes:
    doc: dict = {}
    if draw(st.booleans()):
        doc["rate_hz"] = draw(st.one_of(st.just(RATE_HZ), SCALARS))
    if draw(st.booleans()):
        doc["frames"] = draw(st.one_of(st.integers(-2, 30), st.just(N_FRAMES), SCALARS))
    if draw(st.booleans()):
        doc["start_time"] = draw(st.one_of(st.just(0.0), SCALARS))
    if draw(st.integers(0, 5)) == 0:
        doc[draw(st.sampled_from(["meta", "rate", "fps", "frame"]))] = draw(SCALARS)
    return yaml.safe_dump(doc).encode()


@st.composite
def hostile_bodies_yaml(draw) -> bytes:
    """Bodies with few markers, colliding IDs, non-finite or huge coordinates, odd names."""
    bodies = []
    names = ["tool", "plate", "tool", "", "a/b", ".x", " tool"]
    for _ in range(draw(st.integers(0, 3))):
        markers = {}
        for _ in range(draw(st.integers(0, 5))):
            mid = draw(
                st.one_of(st.sampled_from([1, 2, 3, 4, 101, 102, 103]), st.integers(-5, 2**64), st.text(max_size=2))
            )
            xyz = draw(st.lists(FLOATS, min_size=2, max_size=4))
            markers[mid] = xyz
        bodies.append({"name": draw(st.sampled_from(names)), "markers": markers})
    return yaml.safe_dump({"bodies": bodies}, allow_unicode=True).encode()


@st.composite
def hostile_files(draw) -> dict[str, bytes | None]:
    """A full take folder, one or two of whose files are hostile."""
    fmt = draw(st.sampled_from(["planes", "planes", "readings"]))
    files: dict[str, bytes | None] = dict(template()[fmt])
    for _ in range(draw(st.integers(1, 2))):
        target = draw(
            st.sampled_from(["observations.csv"] * 6 + ["take.yaml", "bodies.yaml", "rig.yaml", "truth/tool.tum"])
        )
        data = template()[fmt][target]
        how = draw(st.sampled_from(["structured", "structured", "truncate", "bytes", "delete"]))
        if target == "observations.csv" and how == "structured":
            files[target] = draw(hostile_csv(data))
        elif target == "take.yaml" and how == "structured":
            files[target] = draw(hostile_take_yaml())
        elif target == "bodies.yaml" and how == "structured":
            files[target] = draw(hostile_bodies_yaml())
        elif how in ("truncate", "structured"):
            files[target] = data[: draw(st.integers(0, len(data) - 1))]
        elif how == "bytes":
            pos = draw(st.integers(0, len(data)))
            files[target] = data[:pos] + draw(st.binary(min_size=1, max_size=40)) + data[pos:]
        else:
            files[target] = None
    return files


# ----------------------------------------------------------------------------------------------
# property tests
# ----------------------------------------------------------------------------------------------


def test_templates_load() -> None:
    for fmt in ("planes", "readings"):
        kind, take = load_all_engines(template()[fmt])
        assert kind == "ok", take
        assert take.n_frames == N_FRAMES and len(take.observations) > 100


@HYPO
@given(files=hostile_files())
def test_hostile_folder_loads_or_fails_with_one_clear_error(files: dict[str, bytes | None]) -> None:
    load_all_engines(files)


@HYPO
@given(data=st.data())
def test_hostile_observations_csv(data: st.DataObject) -> None:
    fmt = data.draw(st.sampled_from(["planes", "readings"]))
    files: dict[str, bytes | None] = dict(template()[fmt])
    files["observations.csv"] = data.draw(hostile_csv(template()[fmt]["observations.csv"]))
    load_all_engines(files)


@HYPO
@given(body=hostile_bodies_yaml(), take_yaml=hostile_take_yaml())
def test_hostile_yaml(body: bytes, take_yaml: bytes) -> None:
    for key, value in (("bodies.yaml", body), ("take.yaml", take_yaml)):
        files: dict[str, bytes | None] = dict(template()["planes"])
        files[key] = value
        load_all_engines(files)


@st.composite
def accepted_csv_edits(draw, lines: list[bytes]) -> list[bytes]:
    """Edits a reader accepts but a tracker may choke on: duplicated rows, known wrong IDs, extreme finite
    offsets / normal scales / sigmas, whole frames removed (planes format, 9 columns)."""
    lines = list(lines)
    for _ in range(draw(st.integers(1, 6))):
        i = draw(st.integers(1, len(lines) - 1))
        f = lines[i].split(b",")
        op = draw(
            st.sampled_from(["duplicate", "marker", "offset", "scale", "axis", "sigma", "drop_frame", "sigma_all"])
        )
        if op == "duplicate":
            lines[i + 1 : i + 1] = [lines[i]] * draw(st.integers(1, 20))
            continue
        if op == "drop_frame":
            lines = lines[:1] + [ln for ln in lines[1:] if not ln.startswith(f[0] + b",")]
            if len(lines) < 2:
                return lines
            continue
        if op == "sigma_all":
            tok = draw(st.sampled_from([b"0", b"4.9e-324", b"1e-300", b"1e300", b"nan", b"1e-12"]))
            lines[1:] = [b",".join(ln.split(b",")[:8] + [tok]) for ln in lines[1:]]
            continue
        if op == "marker":
            f[3] = draw(st.sampled_from([b"1", b"2", b"3", b"4", b"101", b"102", b"103", b"104", b"105", b"106"]))
        elif op == "offset":
            f[7] = draw(st.sampled_from([b"1e300", b"-1e300", b"1e20", b"0", b"-7"]))
        elif op == "scale":  # the same plane, written with a non-unit normal
            k = draw(st.sampled_from([1e200, 1e-5, 3.0, 1e-8]))
            f[4:8] = [repr(float(v) * k).encode() for v in f[4:8]]
        elif op == "axis":
            f[draw(st.integers(4, 6))] = draw(st.sampled_from([b"1e200", b"-1e160", b"1e-300"]))
        elif op == "sigma":
            f[8] = draw(st.sampled_from([b"0", b"4.9e-324", b"1e-300", b"1e300", b"nan", b"1e-12"]))
        lines[i] = b",".join(f)
    return lines


def check_tracks(take: Take, method: str) -> None:
    """Every method on a loaded take: no exception, one output row per frame, valid statuses, finite poses."""
    result = run_method(take, method, {"smoother": {"covariance": False}})
    assert set(result.tracks) == {b.name for b in take.bodies}
    for tr in result.tracks.values():
        assert tr.n_frames == take.n_frames
        assert tr.position.shape == (take.n_frames, 3) and tr.status.shape == (take.n_frames,)
        assert set(tr.status.tolist()) <= set(STATUSES)
        ok = tr.status != "failed"
        assert np.all(np.isfinite(tr.position[ok])) and np.all(np.isfinite(tr.quat[ok])), method
        assert np.all(np.isnan(tr.position[~ok])), method


@settings(HYPO, max_examples=25)
@given(data=st.data())
def test_hostile_but_valid_takes_track_without_raising(data: st.DataObject) -> None:
    """Whatever loads is tracked by every method: no exception, one output row per frame, valid statuses."""
    track_hostile(data)


def track_hostile(data: st.DataObject) -> None:
    files: dict[str, bytes | None] = dict(template()["planes"])
    lines = template()["planes"]["observations.csv"].rstrip(b"\n").split(b"\n")
    files["observations.csv"] = b"\n".join(data.draw(accepted_csv_edits(lines))) + b"\n"
    if data.draw(st.integers(0, 3)) == 0:
        files["truth/tool.tum"] = files["truth/plate.tum"] = None
        files["take.yaml"] = data.draw(hostile_take_yaml())
    kind, take = load_all_engines(files)
    if kind != "ok":
        return
    for method in ("baseline", "fixed-lag", "batch"):
        check_tracks(take, method)


# ----------------------------------------------------------------------------------------------
# the named cases of the issue, each with its expected outcome
# ----------------------------------------------------------------------------------------------


def csv_lines(fmt: str = "planes") -> list[bytes]:
    return template()[fmt]["observations.csv"].rstrip(b"\n").split(b"\n")


def with_csv(lines: list[bytes], fmt: str = "planes", other: dict | None = None) -> dict[str, bytes | None]:
    """The template folder with these observation lines (and other files replaced, None = removed)."""
    files: dict[str, bytes | None] = dict(template()[fmt])
    files["observations.csv"] = b"\n".join(lines) + b"\n"
    files.update(other or {})
    return files


def set_field(line: bytes, j: int, value: str) -> bytes:
    f = line.split(b",")
    f[j] = value.encode()
    return b",".join(f)


def expect_error(files: dict[str, bytes | None], display: str, line: int | None, fragment: str) -> str:
    """The folder fails with an error at ``display:line`` (``line=-1``: at some line) containing ``fragment``."""
    kind, text = load_all_engines(files)
    assert kind == "error", "expected an error"
    if line == -1:
        assert text.startswith(display + ":") and text.split(":")[1].isdigit(), text
    else:
        where = display if line is None else f"{display}:{line}"
        assert text.startswith(where + ": "), text
    assert fragment in text, text
    return text


def bodies_doc(**override) -> bytes:
    doc = yaml.safe_load(template()["planes"]["bodies.yaml"])
    for i, b in enumerate(doc["bodies"]):
        if b["name"] in override:
            doc["bodies"][i]["markers"] = override[b["name"]]
    return yaml.safe_dump(doc).encode()


def test_named_cases_fail_at_their_line() -> None:
    L = csv_lines()
    expect_error(with_csv(L[:1] + [L[1] + b",1"] + L[2:]), "observations.csv", 2, "expected 9 columns")
    expect_error(with_csv(L[:5] + [L[5].rsplit(b",", 2)[0]]), "observations.csv", 6, "truncated last line")
    expect_error(with_csv(L[:3] + [set_field(L[3], 5, "nan")] + L[4:]), "observations.csv", 4, "non-finite plane")
    expect_error(with_csv(L[:3] + [set_field(L[3], 7, "1e309")] + L[4:]), "observations.csv", 4, "non-finite plane")
    expect_error(with_csv(L[:7] + [set_field(L[7], 3, "77")] + L[8:]), "observations.csv", 8, "unknown marker 77")
    expect_error(with_csv(L[:7] + [set_field(L[7], 2, "77")] + L[8:]), "observations.csv", 8, "unknown camera 77")
    expect_error(with_csv(L[:9] + [set_field(L[9], 1, "-0.5")] + L[10:]), "observations.csv", 10, "time goes backwards")
    expect_error(with_csv(L[:9] + [set_field(L[9], 0, str(2**63))] + L[10:]), "observations.csv", 10, "out of range")
    few = {1: [0.0, 0.0, 0.0], 2: [0.1, 0.0, 0.0]}
    expect_error(with_csv(L, other={"bodies.yaml": bodies_doc(tool=few)}), "bodies.yaml", -1, "needs at least 3")
    shared = {101: [0.0, 0.0, 0.0], 2: [0.1, 0.0, 0.0], 3: [0.0, 0.1, 0.0]}
    expect_error(with_csv(L, other={"bodies.yaml": bodies_doc(tool=shared)}), "bodies.yaml", -1, "already used by body")


def test_duplicated_rows_load_and_track() -> None:
    """A duplicated row is a plane measured twice: valid, and every method copes."""
    L = csv_lines()
    kind, take = load_all_engines(with_csv(L[:4] + [L[3]] * 5 + L[4:]))
    assert kind == "ok", take
    assert len(take.observations) == len(L) - 1 + 5
    for method in ("baseline", "fixed-lag", "batch"):
        tr = run_method(take, method, {"smoother": {"covariance": False}}).tracks["tool"]
        assert tr.n_frames == N_FRAMES and (tr.status != "failed").sum() >= N_FRAMES - 2


def test_empty_take_loads_and_tracks_to_all_failed() -> None:
    kind, take = load_all_engines(with_csv([PLANES_HEADER]))
    assert kind == "ok", take
    assert take.n_frames == N_FRAMES and len(take.observations) == 0
    no_frames = yaml.safe_dump({"rate_hz": RATE_HZ}).encode()
    files = with_csv([PLANES_HEADER], other={"take.yaml": no_frames, "truth/tool.tum": None, "truth/plate.tum": None})
    kind, bare = load_all_engines(files)
    assert kind == "ok" and bare.n_frames == 0
    for t in (take, bare):
        for method in ("baseline", "fixed-lag", "batch"):
            result = run_method(t, method)
            for tr in result.tracks.values():
                assert tr.n_frames == t.n_frames and np.all(tr.status == "failed")


@pytest.mark.parametrize("fmt", ["planes", "readings"])
def test_random_bytes_in_every_file(fmt: str) -> None:
    rng = np.random.default_rng(11)
    for name in FILES:
        for _ in range(5):
            files: dict[str, bytes | None] = dict(template()[fmt])
            files[name] = rng.integers(0, 256, int(rng.integers(0, 300)), dtype=np.uint8).tobytes()
            load_all_engines(files)


def no_truth(files: dict[str, bytes | None]) -> dict[str, bytes | None]:
    return {**files, "truth/tool.tum": None, "truth/plate.tum": None}


def test_extreme_but_finite_numbers_give_a_valid_plane_or_an_error() -> None:
    L = csv_lines()
    # |n|² overflows: the plane is still normalised (it used to become a zero normal)
    kind, take = load_all_engines(with_csv(L[:1] + [set_field(set_field(L[1], 4, "1e200"), 5, "0")] + L[2:]))
    assert kind == "ok", take
    nz = float(L[1].split(b",")[6])
    assert np.allclose(take.observations.normal[0], np.array([1e200, 0.0, nz]) / 1e200, rtol=0, atol=1e-15)
    row = b",".join(L[1].split(b",")[:4] + [b"1e300", b"1e300", b"1e300", b"1e300", b"nan"])
    kind, take = load_all_engines(with_csv(L[:1] + [row] + L[2:]))
    assert kind == "ok" and np.allclose(take.observations.normal[0], 3**-0.5) and take.observations.offset[0] > 0.5
    # a tiny normal with a huge offset: d/|n| is no finite plane (it used to load as an infinite offset)
    row = b",".join(L[1].split(b",")[:4] + [b"1e-5", b"0", b"0", b"1e308", b"nan"])
    expect_error(with_csv(L[:1] + [row] + L[2:]), "observations.csv", 2, "overflows")
    # a raw reading so far off the sensor that plane_of would give a zero normal
    R = csv_lines("readings")
    expect_error(with_csv(R[:4] + [set_field(R[4], 4, "1e160")] + R[5:], "readings"), "observations.csv", 5, "sensor")
    kind, _ = load_all_engines(with_csv(R[:4] + [set_field(R[4], 4, "-3e5")] + R[5:], "readings"))
    assert kind == "ok"  # far off the sensor, but still a plane


def test_control_characters_in_yaml_name_their_line() -> None:
    """YAML refuses NUL and other control characters: one line of text at the character's line."""
    for name in ("take.yaml", "bodies.yaml", "rig.yaml"):
        data = template()["planes"][name]
        starts = [0] + [i + 1 for i in range(len(data) - 1) if data[i] == 10]  # line starts
        line = min(3, len(starts))  # the character goes at the start of line 3 (or the last line)
        pos = starts[line - 1]
        for ch in (b"\x00", b"\x07", b"\x1b"):
            expect_error(with_csv(csv_lines(), other={name: data[:pos] + ch + data[pos:]}), name, line, "invalid YAML")


def test_huge_frame_indices_and_degenerate_frame_times_are_errors() -> None:
    L = csv_lines()
    no_frames = yaml.safe_dump({"rate_hz": RATE_HZ}).encode()
    # without `frames` a huge frame index would size every per-frame array (MemoryError before)
    files = with_csv(L + [set_field(L[-1], 0, str(10**15))], other={"take.yaml": no_frames})
    expect_error(files, "observations.csv", len(L) + 1, "exceeds the supported maximum")
    huge = yaml.safe_dump({"rate_hz": RATE_HZ, "frames": 10**15}).encode()
    expect_error(with_csv(L, other={"take.yaml": huge}), "take.yaml", -1, "exceeds the supported maximum")
    # frame times start + k/rate that do not increase in double precision (fixed-lag raised on them)
    for doc in ({"rate_hz": RATE_HZ, "frames": N_FRAMES, "start_time": 1e20}, {"rate_hz": 1e-310}):
        files = no_truth(with_csv(L, other={"take.yaml": yaml.safe_dump(doc).encode()}))
        expect_error(files, "take.yaml", None, "do not increase in double precision")


@pytest.mark.parametrize("rate_hz", [1e-3, 2.0, 1e9])
def test_unusual_frame_rates_track(rate_hz: float) -> None:
    """Frame intervals longer than the fixed-lag window (the smoother used to marginalise the frame it
    was about to output and raise IndexError) or very short ones."""
    doc = yaml.safe_dump({"rate_hz": rate_hz, "frames": N_FRAMES}).encode()
    kind, take = load_all_engines(no_truth(with_csv(csv_lines(), other={"take.yaml": doc})))
    assert kind == "ok", take
    for method in ("baseline", "fixed-lag", "batch"):
        check_tracks(take, method)


@pytest.mark.slow
@settings(HYPO, max_examples=1500)
@given(files=hostile_files())
def test_slow_many_hostile_folders(files: dict[str, bytes | None]) -> None:
    load_all_engines(files)


@pytest.mark.slow
@settings(HYPO, max_examples=300)
@given(data=st.data())
def test_slow_many_hostile_but_valid_takes_track(data: st.DataObject) -> None:
    track_hostile(data)


def test_timed_planes_at_an_absurd_frame_rate_track() -> None:
    """Hypothesis found it: at 4.9e157 Hz the starts' finite-difference twists are 1e156, which the compiled
    composition of timed planes divided by zero on (batch raised mid-take); such frames now keep the exact path."""
    doc = b"rate_hz: 4.866771998193447e+157\n"
    kind, take = load_all_engines(no_truth(with_csv(csv_lines(), other={"take.yaml": doc})))
    assert kind == "ok", take
    for method in ("baseline", "fixed-lag", "batch"):
        check_tracks(take, method)
