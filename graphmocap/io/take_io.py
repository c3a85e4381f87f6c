"""Read and write takes: a take is a folder of small YAML files plus one CSV of plane observations.

Folder layout
-------------
``take.yaml``
    ``rate_hz`` (frame rate, required, > 0), ``frames`` (frame count, optional, default: last observed
    frame + 1), ``start_time`` (seconds, default 0), ``meta`` (optional free-form mapping, kept in
    :attr:`Take.meta`). Frame ``k`` is at ``start_time + k / rate_hz``; these times must increase in
    double precision over the whole take, and a take has at most 10**8 frames.
``bodies.yaml``
    ``bodies: [{name: str, markers: {ID: [x, y, z]}}]``, marker positions in the body frame (metres).
    Marker IDs are unique across all bodies; a body needs at least 3 markers (fewer cannot fix a
    6-DoF pose). Body names must be usable as file names (``truth/<name>.tum``).
``rig.yaml`` (needed for raw readings, optional for planes)
    ``cameras: [{id, position: [x, y, z], rotation: [qx, qy, qz, qw], focal_length_px,
    principal_point_px, pixels, noise_px, nominal_range_m, max_range_m}]`` and an optional top-level
    ``max_range_m`` (default for every camera; infinite when absent). ``noise_px`` defaults to 0,
    ``nominal_range_m`` to 3.0 m (see below). ``rotation`` is camera → world; as an extension it may
    also be a row-major 3×3 matrix ``[[..], [..], [..]]`` — :func:`write_take` uses that form only when
    the quaternion would not reproduce the camera's matrix bit-exactly.
``observations.csv``
    One row per plane, rows ordered by frame (``frame`` and ``time`` non-decreasing). Header either
    ``frame,time,camera,marker,nx,ny,nz,d`` — world planes ``n·p = d`` (metres) — optionally with a
    ninth column ``sigma`` (our extension: the plane-distance sigma in metres, ``nan`` = unknown, 0
    allowed for noise-free data), or ``frame,time,camera,marker,u`` — raw readings in pixels, turned
    into planes with :meth:`LinearCamera.plane_of` of the camera in ``rig.yaml``. ``frame`` is the
    integer frame index, ``time`` the moment that plane was measured (s). A frame without rows is still
    a frame.
``truth/<body>.tum`` (optional)
    TUM lines ``time tx ty tz qx qy qz qw`` (body → world, ``x_world = R x_body + t``). Each line is
    matched to the nearest frame time within ``0.25 / rate_hz``; frames without a line get NaN rows.

Sigma of raw readings (an approximation)
----------------------------------------
A reading noise of ``noise_px`` moves the plane by about ``noise_px · range / f`` metres at the
marker; the marker's range is unknown before tracking, so every reading of camera ``c`` gets
``sigma = noise_px / f · nominal_range_m``, with the camera's ``nominal_range_m`` (default 3.0 m).

Normals
-------
A normal whose norm differs from 1 by more than 1e-12 is rescaled together with its offset,
``(n, d) ← (n, d) / |n|``; closer ones are unit to rounding already and are kept bit-exact (so that a
write/read round trip is exact). A normal with ``|n| < 1e-9`` is an error, and so is a plane whose
normalised offset ``d/|n|`` overflows, or a raw reading so far off the sensor that its plane does.

Errors
------
Every reader raises :class:`~graphmocap.io.errors.TakeFormatError` naming the file and the 1-based
line (``observations.csv:17: unknown camera 9``), never a raw numpy or yaml traceback. YAML files
reject unknown keys (typos in optional keys would otherwise be ignored silently). In
``observations.csv`` a syntax error (wrong column count, a non-number, ...) is reported at its line
unless an earlier line breaks a rule (time going backwards, unknown marker, ...), so the first bad
line is named.

Speed
-----
The CSV is parsed in one pass over the bytes: with numba (the ``fast`` extra) by a compiled
tokenizer whose decimal → double conversion is exact (Clinger's fast path, else double-double
arithmetic with a rounding-boundary check that hands the rare undecided token to Python's
``float``); without numba by ``numpy.loadtxt``'s C parser. Anything unusual (spaces, a bad line)
falls back to a line-by-line pass from the first row the fast parser rejected. Validation is
vectorised. Writing formats column by column with Python's shortest round-trip ``repr``.
"""

from __future__ import annotations

import io
import math
import re
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

import numpy as np
import yaml

from graphmocap.core.geometry import quat_to_rotmat, rotmat_to_quat
from graphmocap.core.model import LinearCamera, ModelError, Observations, Rig, RigidBody, Take
from graphmocap.io.errors import TakeFormatError
from graphmocap.io.tum import FLOAT_RE, QUAT_NORM_TOL, read_tum_rows, write_tum

__all__ = [
    "read_take",
    "read_take_with_readings",
    "write_take",
    "read_bodies",
    "write_bodies",
    "read_rig",
    "write_rig",
    "planes_from_readings",
    "to_plain",
    "DEFAULT_NOMINAL_RANGE_M",
    "PLANE_COLUMNS",
    "PLANE_SIGMA_COLUMNS",
    "READING_COLUMNS",
]

TAKE_FILE = "take.yaml"
BODIES_FILE = "bodies.yaml"
RIG_FILE = "rig.yaml"
OBS_FILE = "observations.csv"
TRUTH_DIR = "truth"

#: Range (m) used for the sigma of raw readings when a camera gives no ``nominal_range_m``.
DEFAULT_NOMINAL_RANGE_M = 3.0
PLANE_COLUMNS = ("frame", "time", "camera", "marker", "nx", "ny", "nz", "d")
PLANE_SIGMA_COLUMNS = PLANE_COLUMNS + ("sigma",)
READING_COLUMNS = ("frame", "time", "camera", "marker", "u")
_HEADERS = {PLANE_COLUMNS: "planes", PLANE_SIGMA_COLUMNS: "planes+sigma", READING_COLUMNS: "readings"}
_INT_COLUMNS = {"frame", "camera", "marker"}

_NORMAL_MIN = 1e-9  # |n| below this is no plane
_NORMAL_RENORM_TOL = 1e-12  # | |n| - 1 | above this: rescale (n, d)
_ROT_ORTHO_TOL = 1e-9  # a 3×3 rotation in rig.yaml must be orthonormal to this
_MAX_FRAMES = 10**8  # ~93 h at 300 Hz; a larger frame index is corruption, and (F, 7) arrays would not fit in memory
_NUMBA_MIN_BYTES = 1 << 20  # smaller CSV bodies go to numpy's parser (no JIT warm-up)
_INT_RE = re.compile(rb"[ \t]*[+-]?[0-9]+[ \t]*\Z")


# ----------------------------------------------------------------------------------------------
# YAML with line numbers
# ----------------------------------------------------------------------------------------------


class _YMap(dict):
    """A YAML mapping that remembers its own line and the line of each key (1-based)."""

    line: int = 1
    lines: dict


class _YSeq(list):
    """A YAML sequence that remembers its own line and the line of each item (1-based)."""

    line: int = 1
    lines: list


class _YamlIssue(Exception):
    def __init__(self, line: int, message: str) -> None:
        super().__init__(message)
        self.line = line
        self.message = message


class _LineLoader(getattr(yaml, "CSafeLoader", yaml.SafeLoader)):  # type: ignore[misc]
    """Safe YAML loader building :class:`_YMap` / :class:`_YSeq` with line numbers."""


def _construct_map(loader: Any, node: Any) -> _YMap:
    loader.flatten_mapping(node)  # resolve "<<" merge keys
    out = _YMap()
    out.line = node.start_mark.line + 1
    out.lines = {}
    for knode, vnode in node.value:
        key = loader.construct_object(knode, deep=True)
        kline = knode.start_mark.line + 1
        try:
            hash(key)
        except TypeError:
            raise _YamlIssue(kline, "a mapping key must be a plain value") from None
        if key in out:
            raise _YamlIssue(kline, f"duplicate key {key!r}")
        out[key] = loader.construct_object(vnode, deep=True)
        out.lines[key] = kline
    return out


def _construct_seq(loader: Any, node: Any) -> _YSeq:
    out = _YSeq(loader.construct_object(child, deep=True) for child in node.value)
    out.line = node.start_mark.line + 1
    out.lines = [child.start_mark.line + 1 for child in node.value]
    return out


_LineLoader.add_constructor("tag:yaml.org,2002:map", _construct_map)
_LineLoader.add_constructor("tag:yaml.org,2002:seq", _construct_seq)

_REQUIRED = object()


class _Doc:
    """One YAML file under validation; every check raises :class:`TakeFormatError` at the right line."""

    def __init__(self, path: Path, display: str) -> None:
        self.path = path
        self.display = display

    def fail(self, line: int | None, message: str) -> NoReturn:
        raise TakeFormatError(self.path, line, message, display=self.display) from None  # no chained yaml/OS traceback

    def load(self) -> _YMap:
        try:
            raw = self.path.read_bytes()
        except FileNotFoundError:
            self.fail(None, "file not found")
        except OSError as exc:
            self.fail(None, f"cannot read file ({exc.strerror or exc})")
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            self.fail(raw[: exc.start].count(b"\n") + 1, "not UTF-8 text")
        try:
            doc = yaml.load(text, Loader=_LineLoader)  # noqa: S506 - a SafeLoader subclass
        except _YamlIssue as exc:
            self.fail(exc.line, exc.message)
        except yaml.MarkedYAMLError as exc:
            mark = exc.problem_mark or exc.context_mark
            what = exc.problem or exc.context or "syntax error"
            # libyaml marks the end of a file without a final newline one line past its last line
            line = None if mark is None else min(mark.line + 1, text.count("\n") + 1)
            self.fail(line, f"invalid YAML: {what}")
        except yaml.YAMLError as exc:
            pos = getattr(exc, "position", None)  # a ReaderError: a character YAML does not allow (NUL, ...)
            line = None if pos is None else text.count("\n", 0, pos) + 1
            what = str(exc).splitlines()[0] if str(exc).strip() else "syntax error"  # one line: no "in <string>"
            self.fail(line, f"invalid YAML: {what}")
        if doc is None:
            self.fail(None, "empty file")
        if not isinstance(doc, _YMap):
            self.fail(1, f"expected a mapping at the top level, got {_kind(doc)}")
        return doc

    # -- structure -------------------------------------------------------------------------------
    def keys(self, m: _YMap, where: str, required: tuple[str, ...], optional: tuple[str, ...] = ()) -> None:
        allowed = set(required) | set(optional)
        for k in m:
            if k not in allowed:
                self.fail(m.lines[k], f"{where}unknown key {k!r} (allowed: {', '.join(required + optional)})")
        for k in required:
            if k not in m:
                self.fail(m.line, f"{where}missing key {k!r}")

    def mapping(self, m: _YMap, key: str, where: str = "") -> _YMap:
        v = m[key]
        if not isinstance(v, _YMap):
            self.fail(m.lines[key], f"{where}{key} must be a mapping, got {_kind(v)}")
        return v

    def sequence(self, m: _YMap, key: str, where: str = "") -> _YSeq:
        v = m[key]
        if not isinstance(v, _YSeq):
            self.fail(m.lines[key], f"{where}{key} must be a list, got {_kind(v)}")
        return v

    # -- scalars -----------------------------------------------------------------------------------
    def number(
        self,
        m: _YMap,
        key: str,
        where: str = "",
        *,
        default: Any = _REQUIRED,
        positive: bool = False,
        nonneg: bool = False,
        allow_inf: bool = False,
    ) -> float:
        if key not in m:
            if default is _REQUIRED:
                self.fail(m.line, f"{where}missing key {key!r}")
            return default
        return self.as_number(
            m[key], m.lines[key], f"{where}{key}", positive=positive, nonneg=nonneg, allow_inf=allow_inf
        )

    def as_number(
        self, v: Any, line: int, what: str, *, positive: bool = False, nonneg: bool = False, allow_inf: bool = False
    ) -> float:
        if isinstance(v, str) and FLOAT_RE.match(v.encode("ascii", errors="replace")):
            x = float(v)  # PyYAML (YAML 1.1) reads "1e-3" as a string: accept numeric strings
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            x = float(v)
        else:
            self.fail(line, f"{what} must be a number, got {_kind(v)}")
        if math.isnan(x) or (math.isinf(x) and not (allow_inf and x > 0)):
            self.fail(line, f"{what} must be finite, got {x}")
        if positive and not x > 0:
            self.fail(line, f"{what} must be > 0, got {x!r}")
        if nonneg and not x >= 0:
            self.fail(line, f"{what} must be >= 0, got {x!r}")
        return x

    def integer(
        self, m: _YMap, key: str, where: str = "", *, default: Any = _REQUIRED, min_value: int | None = None
    ) -> int:
        if key not in m:
            if default is _REQUIRED:
                self.fail(m.line, f"{where}missing key {key!r}")
            return default
        return self.as_integer(m[key], m.lines[key], f"{where}{key}", min_value=min_value)

    def as_integer(self, v: Any, line: int, what: str, *, min_value: int | None = None) -> int:
        if not isinstance(v, int) or isinstance(v, bool):
            self.fail(line, f"{what} must be an integer, got {_kind(v)}")
        if min_value is not None and v < min_value:
            self.fail(line, f"{what} must be >= {min_value}, got {v}")
        if abs(v) >= 2**63:
            self.fail(line, f"{what} is out of range")
        return int(v)

    def vector(self, m: _YMap, key: str, n: int, where: str = "") -> np.ndarray:
        v = m[key]
        line = m.lines[key]
        if not isinstance(v, _YSeq) or len(v) != n:
            self.fail(line, f"{where}{key} must be a list of {n} numbers, got {_kind(v)}")
        return np.array([self.as_number(x, v.lines[i], f"{where}{key}[{i}]") for i, x in enumerate(v)], dtype=float)


def _kind(v: Any) -> str:
    if isinstance(v, _YSeq):
        return f"a list of {len(v)}"
    if isinstance(v, _YMap):
        return "a mapping"
    if v is None:
        return "nothing (null)"
    if isinstance(v, str):
        return f"the text {v!r}" if len(v) <= 40 else "a text"
    return f"{type(v).__name__} {v!r}"


def _plain_yaml(v: Any) -> Any:
    """_YMap/_YSeq → dict/list, recursively."""
    if isinstance(v, dict):
        return {k: _plain_yaml(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_plain_yaml(x) for x in v]
    return v


class _Skip:
    pass


def to_plain(obj: Any, *, json_safe: bool = False) -> Any:
    """Convert ``obj`` into plain Python data for YAML (or strict JSON with ``json_safe``).

    numpy arrays become lists, numpy scalars Python scalars, tuples lists, paths strings. Entries that
    cannot be represented are dropped (they are returned as an internal marker at the top level, which
    callers treat as "nothing"). With ``json_safe`` mapping keys become strings and non-finite floats
    ``None`` (strict JSON has no NaN).
    """
    if isinstance(obj, Mapping):
        out = {}
        for k, v in obj.items():
            pk = to_plain(k, json_safe=False)
            if isinstance(pk, _Skip) or isinstance(pk, (list, dict)):
                continue
            if json_safe and not isinstance(pk, str):
                pk = str(pk)
            pv = to_plain(v, json_safe=json_safe)
            if not isinstance(pv, _Skip):
                out[pk] = pv
        return out
    if isinstance(obj, np.ndarray):
        return to_plain(obj.tolist(), json_safe=json_safe)
    if isinstance(obj, (list, tuple)):
        items = [to_plain(v, json_safe=json_safe) for v in obj]
        return [v for v in items if not isinstance(v, _Skip)]
    if isinstance(obj, np.generic):
        return to_plain(obj.item(), json_safe=json_safe)
    if isinstance(obj, bool) or obj is None or isinstance(obj, str):
        return obj
    if isinstance(obj, int):
        return int(obj)
    if isinstance(obj, float):
        x = float(obj)
        return None if (json_safe and not math.isfinite(x)) else x
    if isinstance(obj, Path):
        return str(obj)
    return _Skip()


def _dump_yaml(doc: dict, path: Path) -> None:
    text = yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, allow_unicode=True, width=1000)
    path.write_text(text, encoding="utf-8")


# ----------------------------------------------------------------------------------------------
# take.yaml, bodies.yaml, rig.yaml
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _TakeHeader:
    rate_hz: float
    frames: int | None
    start_time: float
    meta: dict


def _read_take_yaml(path: Path, display: str = TAKE_FILE) -> _TakeHeader:
    doc = _Doc(path, display)
    m = doc.load()
    doc.keys(m, "", ("rate_hz",), ("frames", "start_time", "meta"))
    rate = doc.number(m, "rate_hz", positive=True)
    frames = doc.integer(m, "frames", default=None, min_value=0)
    if frames is not None and frames > _MAX_FRAMES:
        doc.fail(m.lines["frames"], f"frames {frames} exceeds the supported maximum {_MAX_FRAMES}")
    start = doc.number(m, "start_time", default=0.0)
    meta: dict = {}
    if "meta" in m and m["meta"] is not None:
        meta = _plain_yaml(doc.mapping(m, "meta"))
    return _TakeHeader(rate, frames, start, meta)


def _take_yaml_doc(take: Take) -> dict:
    doc: dict = {"rate_hz": float(take.rate_hz), "frames": int(take.n_frames), "start_time": float(take.start_time)}
    if take.meta:
        meta = to_plain(take.meta)
        dropped = sorted(str(k) for k in take.meta if str(k) not in {str(j) for j in meta})
        if dropped:
            warnings.warn(f"take.meta entries not representable in YAML were not written: {dropped}", stacklevel=3)
        if meta:
            doc["meta"] = meta
    return doc


def write_take_yaml(take: Take, path: str | Path) -> None:
    """Write ``take.yaml`` (rate, frame count, start time, meta) for ``take``."""
    _dump_yaml(_take_yaml_doc(take), Path(path))


_BAD_NAME = re.compile(r"[/\\\x00-\x1f]")


def read_bodies(path: str | Path, *, display: str | None = None) -> tuple[RigidBody, ...]:
    """Read ``bodies.yaml``.

    Returns
    -------
    tuple of RigidBody, in file order, markers in file order (body frame, metres).

    Raises
    ------
    TakeFormatError
        Bad YAML, missing/unknown keys, wrong types, non-finite coordinates, duplicate body names,
        duplicate marker IDs (also across bodies), a body with fewer than 3 markers.
    """
    path = Path(path)
    doc = _Doc(path, BODIES_FILE if display is None else display)
    m = doc.load()
    doc.keys(m, "", ("bodies",))
    seq = doc.sequence(m, "bodies")
    if not seq:
        doc.fail(m.lines["bodies"], "no bodies")
    bodies: list[RigidBody] = []
    names: dict[str, int] = {}
    owner: dict[int, tuple[str, int]] = {}  # marker ID → (body, line)
    for i, entry in enumerate(seq):
        line = seq.lines[i]
        if not isinstance(entry, _YMap):
            doc.fail(line, f"bodies[{i}] must be a mapping with name and markers, got {_kind(entry)}")
        doc.keys(entry, f"bodies[{i}]: ", ("name", "markers"))
        name = entry["name"]
        nline = entry.lines["name"]
        if not isinstance(name, str) or not name.strip():
            doc.fail(nline, f"bodies[{i}]: name must be a non-empty text, got {_kind(name)}")
        if name != name.strip() or name.startswith(".") or _BAD_NAME.search(name):
            doc.fail(nline, f"body name {name!r} cannot be used as a file name (no slashes, leading dot or blanks)")
        if name in names:
            doc.fail(nline, f"duplicate body name {name!r} (first on line {names[name]})")
        names[name] = nline
        where = f"body {name!r}: "
        markers = doc.mapping(entry, "markers", where)
        ids: list[int] = []
        pts: list[np.ndarray] = []
        for mid, xyz in markers.items():
            mline = markers.lines[mid]
            mid_i = doc.as_integer(mid, mline, f"{where}marker ID")
            if mid_i in owner:
                other, oline = owner[mid_i]
                doc.fail(mline, f"{where}marker ID {mid_i} already used by body {other!r} (line {oline})")
            owner[mid_i] = (name, mline)
            if not isinstance(xyz, _YSeq) or len(xyz) != 3:
                doc.fail(mline, f"{where}marker {mid_i} must be [x, y, z], got {_kind(xyz)}")
            pts.append(
                np.array([doc.as_number(x, xyz.lines[k], f"{where}marker {mid_i}[{k}]") for k, x in enumerate(xyz)])
            )
            ids.append(mid_i)
        if len(ids) < 3:
            doc.fail(entry.line, f"{where}has {len(ids)} marker(s); a body needs at least 3 to fix a 6-DoF pose")
        bodies.append(RigidBody(name, np.array(ids, dtype=np.int64), np.array(pts, dtype=float)))
    return tuple(bodies)


def write_bodies(bodies: tuple[RigidBody, ...] | list[RigidBody], path: str | Path) -> None:
    """Write ``bodies.yaml`` (marker order kept, coordinates repr-exact)."""
    doc = {
        "bodies": [
            {
                "name": b.name,
                "markers": {
                    int(i): [float(v) for v in p] for i, p in zip(b.marker_ids.tolist(), b.points, strict=True)
                },
            }
            for b in bodies
        ]
    }
    _dump_yaml(doc, Path(path))


def read_rig(path: str | Path, *, display: str | None = None) -> tuple[Rig, dict[int, float]]:
    """Read ``rig.yaml``.

    Returns
    -------
    rig : Rig, cameras in file order
    nominal_range_m : dict camera ID → range (m) used for the sigma of raw readings

    Raises
    ------
    TakeFormatError
        Bad YAML, missing/unknown keys, wrong types, duplicate camera IDs, a zero quaternion or a
        quaternion whose norm is not 1 within 1e-3, a 3×3 rotation that is not a rotation, non-positive
        focal length / pixel count / ranges, negative noise.
    """
    path = Path(path)
    doc = _Doc(path, RIG_FILE if display is None else display)
    m = doc.load()
    doc.keys(m, "", ("cameras",), ("max_range_m",))
    max_range = doc.number(m, "max_range_m", default=math.inf, positive=True, allow_inf=True)
    seq = doc.sequence(m, "cameras")
    if not seq:
        doc.fail(m.lines["cameras"], "no cameras")
    cams: list[LinearCamera] = []
    nominal: dict[int, float] = {}
    seen: dict[int, int] = {}
    required = ("id", "position", "rotation", "focal_length_px", "principal_point_px", "pixels")
    optional = ("noise_px", "nominal_range_m", "max_range_m")
    for i, c in enumerate(seq):
        line = seq.lines[i]
        if not isinstance(c, _YMap):
            doc.fail(line, f"cameras[{i}] must be a mapping, got {_kind(c)}")
        doc.keys(c, f"cameras[{i}]: ", required, optional)
        cid = doc.integer(c, "id", f"cameras[{i}]: ")
        if cid in seen:
            doc.fail(c.lines["id"], f"duplicate camera id {cid} (first on line {seen[cid]})")
        seen[cid] = c.lines["id"]
        where = f"camera {cid}: "
        position = doc.vector(c, "position", 3, where)
        rotation = _read_rotation(doc, c, where)
        focal = doc.number(c, "focal_length_px", where, positive=True)
        u0 = doc.number(c, "principal_point_px", where)
        pixels = doc.integer(c, "pixels", where, min_value=1)
        noise = doc.number(c, "noise_px", where, default=0.0, nonneg=True)
        nominal[cid] = doc.number(c, "nominal_range_m", where, default=DEFAULT_NOMINAL_RANGE_M, positive=True)
        cam_range = doc.number(c, "max_range_m", where, default=max_range, positive=True, allow_inf=True)
        cams.append(LinearCamera(cid, position, rotation, focal, u0, pixels, noise, cam_range))
    return Rig(tuple(cams)), nominal


def _read_rotation(doc: _Doc, c: _YMap, where: str) -> np.ndarray:
    v = c["rotation"]
    line = c.lines["rotation"]
    if isinstance(v, _YSeq) and len(v) == 4 and not any(isinstance(x, _YSeq) for x in v):
        q = np.array([doc.as_number(x, v.lines[k], f"{where}rotation[{k}]") for k, x in enumerate(v)])
        qn = float(np.linalg.norm(q))
        if abs(qn - 1.0) > QUAT_NORM_TOL:
            doc.fail(line, f"{where}rotation quaternion [qx, qy, qz, qw] has norm {qn:.6g}, expected 1")
        return q  # LinearCamera turns it into R with quat_to_rotmat
    if isinstance(v, _YSeq) and len(v) == 3 and all(isinstance(r, _YSeq) and len(r) == 3 for r in v):
        R = np.array(
            [
                [doc.as_number(x, r.lines[k], f"{where}rotation[{j}][{k}]") for k, x in enumerate(r)]
                for j, r in enumerate(v)
            ]
        )
        ortho = float(np.max(np.abs(R.T @ R - np.eye(3))))  # RᵀR = I
        if ortho > _ROT_ORTHO_TOL or np.linalg.det(R) <= 0:
            doc.fail(
                line,
                f"{where}rotation matrix is not a rotation (|RᵀR − I| = {ortho:.3g}, det = {np.linalg.det(R):.6g})",
            )
        return R
    doc.fail(line, f"{where}rotation must be [qx, qy, qz, qw] (or a 3×3 matrix), got {_kind(v)}")


def write_rig(rig: Rig, path: str | Path, nominal_range_m: float | Mapping[int, float] | None = None) -> None:
    """Write ``rig.yaml``.

    Parameters
    ----------
    rig : the cameras.
    path : file to write.
    nominal_range_m : range (m) behind the sigma of raw readings: one value for all cameras or a
        mapping camera ID → value; cameras not given get :data:`DEFAULT_NOMINAL_RANGE_M`.
    """
    ranges = {c.max_range_m for c in rig.cameras}
    common = ranges.pop() if len(ranges) == 1 else None
    cams = []
    for c in rig.cameras:
        q = rotmat_to_quat(c.rotation)
        q_list = [float(v) for v in q]
        if np.array_equal(quat_to_rotmat(np.array(q_list)), c.rotation):
            rot: list = q_list
        else:  # the quaternion would not give the same matrix back bit-exactly: store the matrix
            rot = [[float(v) for v in row] for row in c.rotation]
        entry: dict = {
            "id": int(c.id),
            "position": [float(v) for v in c.position],
            "rotation": rot,
            "focal_length_px": float(c.focal_length_px),
            "principal_point_px": float(c.principal_point_px),
            "pixels": int(c.pixels),
            "noise_px": float(c.noise_px),
            "nominal_range_m": _nominal_for(nominal_range_m, int(c.id)),
        }
        if common is None:
            entry["max_range_m"] = float(c.max_range_m)
        cams.append(entry)
    doc: dict = {}
    if common is not None and math.isfinite(common):
        doc["max_range_m"] = float(common)
    doc["cameras"] = cams
    _dump_yaml(doc, Path(path))


def _nominal_for(nominal_range_m: float | Mapping[int, float] | None, cam_id: int) -> float:
    if nominal_range_m is None:
        return DEFAULT_NOMINAL_RANGE_M
    if isinstance(nominal_range_m, Mapping):
        return float(nominal_range_m.get(cam_id, DEFAULT_NOMINAL_RANGE_M))
    return float(nominal_range_m)


# ----------------------------------------------------------------------------------------------
# raw readings → planes
# ----------------------------------------------------------------------------------------------


def planes_from_readings(
    rig: Rig,
    camera: np.ndarray,
    u: np.ndarray,
    nominal_range_m: float | Mapping[int, float] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World planes and sigmas of raw readings, exactly as :func:`read_take` computes them.

    Parameters
    ----------
    rig : the cameras.
    camera : (N,) camera ID of each reading (every ID must be in ``rig``).
    u : (N,) readings (px).
    nominal_range_m : see :func:`write_rig` (default 3.0 m for every camera).

    Returns
    -------
    normals : (N, 3) unit world normals
    offsets : (N,) ``d`` (m), the plane being ``n·p = d``
    sigma : (N,) ``noise_px / f · nominal_range_m`` (m), constant per camera (an approximation:
        the true ``σ_u·q_z/f`` needs the marker's unknown range ``q_z``)
    """
    camera = np.asarray(camera, dtype=np.int64).reshape(-1)
    u = np.asarray(u, dtype=float).reshape(-1)
    if camera.shape != u.shape:
        raise ValueError(f"planes_from_readings: camera {camera.shape} and u {u.shape} differ")
    normals = np.full((u.shape[0], 3), np.nan)
    offsets = np.full(u.shape[0], np.nan)
    sigma = np.full(u.shape[0], np.nan)
    covered = np.zeros(u.shape[0], dtype=bool)
    for cam in rig.cameras:
        rows = np.flatnonzero(camera == cam.id)
        if rows.size == 0:
            continue
        n, d = cam.plane_of(u[rows])
        normals[rows] = n
        offsets[rows] = d
        sigma[rows] = cam.noise_px / cam.focal_length_px * _nominal_for(nominal_range_m, cam.id)  # σ ≈ σ_u·r/f
        covered[rows] = True
    if not np.all(covered):
        raise ValueError(f"planes_from_readings: camera {int(camera[~covered][0])} is not in the rig")
    return normals, offsets, sigma


# ----------------------------------------------------------------------------------------------
# CSV parsing
# ----------------------------------------------------------------------------------------------

# 10**k as an exact double-double (hi + lo) for k <= 44 (5**44 has 103 significant bits).
_P10_HI = np.array([float(10**k) for k in range(45)])
_P10_LO = np.array([float(10**k - int(float(10**k))) for k in range(45)])
_FALLBACK_CAPACITY = 1 << 16


def _csv_kernel(buf, kinds, slot, ints, floats, p10_hi, p10_lo, fb_row, fb_col, fb_start, fb_end):  # pragma: no cover
    """Tokenise and convert ``buf`` (CSV rows, no header) — compiled with numba, see :func:`_kernel`.

    ``kinds[c]`` is 0 for an integer column, 1 for a float column; ``slot[c]`` its column in ``ints`` /
    ``floats``. Floats are converted exactly: ``D·10^e`` with ``D < 2^53`` and ``|e| <= 22`` is one
    correctly rounded operation (Clinger); otherwise double-double arithmetic gives the value to
    ~2^-101 relative and the result is accepted only when the ±2^-95 interval around it rounds to the
    same double; the rest (also > 18 digits or ``|e| > 44``) are listed in ``fb_*`` for Python's
    ``float``.

    Returns ``(status, row, offset, n_fallback)``: status 0 = all rows parsed; 1 = the row ``row``
    (starting at byte ``offset``) is not in the simple grammar; 2 = fallback list full at ``row``.
    """
    n = buf.shape[0]
    ncols = kinds.shape[0]
    nrows = ints.shape[0]
    cap = fb_row.shape[0]
    split = 134217729.0  # 2^27 + 1, Veltkamp splitting constant
    tol_rel = 2.524354896707238e-29  # 2^-95
    pos = 0
    nfb = 0
    for row in range(nrows):
        row_start = pos
        for col in range(ncols):
            start = pos
            neg = False
            if pos < n and (buf[pos] == 45 or buf[pos] == 43):  # '-' '+'
                neg = buf[pos] == 45
                pos += 1
            if kinds[col] == 0:
                v = 0
                nd = 0
                while pos < n and buf[pos] >= 48 and buf[pos] <= 57:
                    v = v * 10 + (buf[pos] - 48)
                    nd += 1
                    pos += 1
                if nd == 0 or nd > 18:
                    return 1, row, row_start, nfb
                ints[row, slot[col]] = -v if neg else v
            else:
                D = 0
                nd = 0
                e = 0
                anyd = False
                over = False
                while pos < n and buf[pos] >= 48 and buf[pos] <= 57:
                    anyd = True
                    c = buf[pos] - 48
                    if D == 0 and c == 0:
                        pass  # leading zero
                    elif nd < 18:
                        D = D * 10 + c
                        nd += 1
                    else:
                        over = True
                        e += 1
                    pos += 1
                if pos < n and buf[pos] == 46:  # '.'
                    pos += 1
                    while pos < n and buf[pos] >= 48 and buf[pos] <= 57:
                        anyd = True
                        c = buf[pos] - 48
                        if D == 0 and c == 0:
                            e -= 1
                        elif nd < 18:
                            D = D * 10 + c
                            nd += 1
                            e -= 1
                        else:
                            over = True
                        pos += 1
                if not anyd:  # nan, inf, infinity (any case)
                    val = 0.0
                    if (
                        pos + 3 <= n
                        and (buf[pos] | 32) == 110
                        and (buf[pos + 1] | 32) == 97
                        and (buf[pos + 2] | 32) == 110
                    ):
                        val = np.nan
                        pos += 3
                    elif (
                        pos + 3 <= n
                        and (buf[pos] | 32) == 105
                        and (buf[pos + 1] | 32) == 110
                        and (buf[pos + 2] | 32) == 102
                    ):
                        val = np.inf
                        pos += 3
                        if (
                            pos + 5 <= n
                            and (buf[pos] | 32) == 105
                            and (buf[pos + 1] | 32) == 110
                            and (buf[pos + 2] | 32) == 105
                            and (buf[pos + 3] | 32) == 116
                            and (buf[pos + 4] | 32) == 121
                        ):
                            pos += 5
                    else:
                        return 1, row, row_start, nfb
                    floats[row, slot[col]] = -val if neg else val
                else:
                    if pos < n and (buf[pos] == 101 or buf[pos] == 69):  # 'e' 'E'
                        pos += 1
                        eneg = False
                        if pos < n and (buf[pos] == 45 or buf[pos] == 43):
                            eneg = buf[pos] == 45
                            pos += 1
                        ev = 0
                        ne = 0
                        while pos < n and buf[pos] >= 48 and buf[pos] <= 57:
                            if ev < 100000:
                                ev = ev * 10 + (buf[pos] - 48)
                            ne += 1
                            pos += 1
                        if ne == 0:
                            return 1, row, row_start, nfb
                        e += -ev if eneg else ev
                    ok = True
                    val = 0.0
                    if over:
                        ok = False
                    elif D == 0:
                        val = 0.0
                    elif D < 9007199254740992 and e >= -22 and e <= 22:
                        # Clinger: both operands exact, one rounding
                        val = float(D) * p10_hi[e] if e >= 0 else float(D) / p10_hi[-e]
                    elif e > 44 or e < -44:
                        ok = False
                    else:
                        dh = float(D)
                        dl = float(D - np.int64(dh))  # D = dh + dl exactly (|D| < 2^63)
                        if e >= 0:
                            ph = p10_hi[e]
                            pl = p10_lo[e]
                            # two_prod(dh, ph): p + pe = dh·ph exactly
                            p = dh * ph
                            t = split * dh
                            ah = t - (t - dh)
                            al = dh - ah
                            t = split * ph
                            bh = t - (t - ph)
                            bl = ph - bh
                            pe = ((ah * bh - p) + ah * bl + al * bh) + al * bl
                            pe += dh * pl + dl * ph + dl * pl  # cross terms of (dh + dl)(ph + pl)
                            h = p + pe
                            lo = pe - (h - p)
                        else:
                            ph = p10_hi[-e]
                            pl = p10_lo[-e]
                            q1 = dh / ph
                            # two_prod(q1, ph)
                            t1 = q1 * ph
                            t = split * q1
                            ah = t - (t - q1)
                            al = q1 - ah
                            t = split * ph
                            bh = t - (t - ph)
                            bl = ph - bh
                            t2 = ((ah * bh - t1) + ah * bl + al * bh) + al * bl
                            r = ((dh - t1) - t2) + dl - q1 * pl  # remainder D − q1·P
                            q2 = r / ph
                            h = q1 + q2
                            lo = q2 - (h - q1)
                        tol = h * tol_rel
                        # accept h only if everything within ±tol of h + lo rounds to h
                        ok = (h + (lo + tol)) == h and (h + (lo - tol)) == h
                        val = h
                    if not ok:
                        if nfb >= cap:
                            return 2, row, row_start, nfb
                        fb_row[nfb] = row
                        fb_col[nfb] = slot[col]
                        fb_start[nfb] = start
                        fb_end[nfb] = pos
                        nfb += 1
                    floats[row, slot[col]] = -val if neg else val
            if col < ncols - 1:
                if pos < n and buf[pos] == 44:  # ','
                    pos += 1
                else:
                    return 1, row, row_start, nfb
            else:
                if pos < n and buf[pos] == 13:  # '\r\n'
                    pos += 1
                    if pos < n and buf[pos] == 10:
                        pos += 1
                    else:
                        return 1, row, row_start, nfb
                elif pos < n and buf[pos] == 10:
                    pos += 1
                elif pos != n:
                    return 1, row, row_start, nfb
    if pos != n:
        return 1, nrows, pos, nfb
    return 0, nrows, pos, nfb


_KERNEL: Any = None


def _kernel() -> Any:
    """The numba-compiled :func:`_csv_kernel` (compiled, or loaded from numba's cache, on first use)."""
    global _KERNEL
    if _KERNEL is None:
        import numba  # optional dependency ("fast" extra)

        _KERNEL = numba.njit(cache=True, nogil=True)(_csv_kernel)
    return _KERNEL


def _numba_available() -> bool:
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


@dataclass
class _Table:
    """Parsed CSV rows: integer columns, float columns, and the first syntax error (rows before it)."""

    ints: np.ndarray
    floats: np.ndarray
    error: TakeFormatError | None


class _Csv:
    """One CSV file under parsing: columns, kinds, where its rows start."""

    def __init__(self, path: Path, display: str, columns: tuple[str, ...], first_line: int = 2) -> None:
        self.path = path
        self.display = display
        self.columns = columns
        self.kinds = tuple(0 if c in _INT_COLUMNS else 1 for c in columns)
        self.first_line = first_line
        self.n_int = sum(1 for k in self.kinds if k == 0)
        self.n_float = len(self.kinds) - self.n_int

    def error(self, line: int | None, message: str) -> TakeFormatError:
        return TakeFormatError(self.path, line, message, display=self.display)

    def parse(self, data: bytes, start: int, end: int, engine: str = "auto") -> _Table:
        """Parse the rows in ``data[start:end]`` (the file without its header line and trailing blanks)."""
        if end <= start:
            return _Table(np.zeros((0, self.n_int), np.int64), np.zeros((0, self.n_float)), None)
        if engine == "auto":
            engine = "numba" if end - start >= _NUMBA_MIN_BYTES and _numba_available() else "numpy"
        if engine == "numba":
            return self._parse_numba(data, start, end)
        body = data[start:end]
        if engine == "numpy":
            table = self._parse_numpy(body)
            return table if table is not None else self._parse_python(body, 0)
        if engine == "python":
            return self._parse_python(body, 0)
        raise ValueError(f"unknown CSV engine {engine!r} (auto, numba, numpy, python)")

    def _parse_numba(self, data: bytes, start: int, end: int) -> _Table:
        kinds = np.array(self.kinds, dtype=np.int64)
        slot = np.zeros(len(kinds), dtype=np.int64)
        slot[kinds == 0] = np.arange(self.n_int)
        slot[kinds == 1] = np.arange(self.n_float)
        nrows = data.count(b"\n", start, end) + 1
        ints = np.empty((nrows, self.n_int), np.int64)
        floats = np.empty((nrows, self.n_float), np.float64)
        fb = [np.empty(_FALLBACK_CAPACITY, np.int64) for _ in range(4)]
        buf = np.frombuffer(data, dtype=np.uint8, count=end - start, offset=start)  # a view, no copy
        status, row, offset, nfb = _kernel()(buf, kinds, slot, ints, floats, _P10_HI, _P10_LO, *fb)
        good = nrows if status == 0 else int(row)
        fb_row, fb_col, fb_start, fb_end = (a[:nfb] for a in fb)
        for r, c, s, e in zip(fb_row.tolist(), fb_col.tolist(), fb_start.tolist(), fb_end.tolist(), strict=True):
            if r < good:
                floats[r, c] = float(data[start + s : start + e])  # tokens the exact fast conversion left undecided
        if status == 0:
            return _Table(ints, floats, None)
        rest = self._parse_python(data[start + int(offset) : end], good)
        return _Table(
            np.concatenate([ints[:good], rest.ints]), np.concatenate([floats[:good], rest.floats]), rest.error
        )

    def _parse_numpy(self, body: bytes) -> _Table | None:
        dtype = np.dtype([(f"c{i}", np.int64 if k == 0 else np.float64) for i, k in enumerate(self.kinds)])
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error")
                rec = np.loadtxt(io.BytesIO(body), delimiter=",", dtype=dtype, comments=None, ndmin=1)
        except Exception:  # anything unusual: the line-by-line pass names the line
            return None
        if rec.shape[0] != body.count(b"\n") + 1:  # loadtxt skips blank lines; we do not
            return None
        ints = np.empty((rec.shape[0], self.n_int), np.int64)
        floats = np.empty((rec.shape[0], self.n_float), np.float64)
        ji = jf = 0
        for i, k in enumerate(self.kinds):
            if k == 0:
                ints[:, ji] = rec[f"c{i}"]
                ji += 1
            else:
                floats[:, jf] = rec[f"c{i}"]
                jf += 1
        return _Table(ints, floats, None)

    def _parse_python(self, chunk: bytes, first_row: int) -> _Table:
        """Line-by-line reference parser for ``chunk`` whose first line is row ``first_row``."""
        ncols = len(self.columns)
        int_rows: list[list[int]] = []
        float_rows: list[list[float]] = []
        error: TakeFormatError | None = None
        lines = chunk.split(b"\n")
        for k, raw in enumerate(lines):
            lineno = self.first_line + first_row + k
            line = raw[:-1] if raw.endswith(b"\r") else raw
            if not line.strip():
                error = self.error(lineno, "empty line")
                break
            fields = line.split(b",")
            if len(fields) != ncols:
                msg = f"expected {ncols} columns ({','.join(self.columns)}), got {len(fields)}"
                if k == len(lines) - 1 and len(fields) < ncols:
                    msg += " (truncated last line?)"
                error = self.error(lineno, msg)
                break
            irow: list[int] = []
            frow: list[float] = []
            for name, kind, f in zip(self.columns, self.kinds, fields, strict=True):
                if kind == 0:
                    if not _INT_RE.match(f):
                        error = self.error(lineno, f"{name} must be an integer, got {_token(f)}")
                        break
                    v = int(f)
                    if abs(v) >= 2**63:
                        error = self.error(lineno, f"{name} {_token(f)} is out of range")
                        break
                    irow.append(v)
                else:
                    if not FLOAT_RE.match(f):
                        error = self.error(lineno, f"{name} must be a number, got {_token(f)}")
                        break
                    frow.append(float(f))
            if error is not None:
                break
            int_rows.append(irow)
            float_rows.append(frow)
        ints = np.array(int_rows, dtype=np.int64).reshape(-1, self.n_int)
        floats = np.array(float_rows, dtype=np.float64).reshape(-1, self.n_float)
        return _Table(ints, floats, error)


def _token(f: bytes, limit: int = 40) -> str:
    s = f.decode("utf-8", errors="replace").strip()
    return repr(s if len(s) <= limit else s[:limit] + "...")


def _read_csv_file(path: Path, display: str) -> tuple[tuple[str, ...], bytes, int, int]:
    """Header columns of a CSV file, its bytes and the ``[start, end)`` byte range of its rows.

    The range excludes the header line and trailing blanks; no copy of the (possibly 100 MB) data is
    made.
    """
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise TakeFormatError(path, None, "file not found", display=display) from None
    except OSError as exc:
        raise TakeFormatError(path, None, f"cannot read file ({exc.strerror or exc})", display=display) from None
    begin = 3 if data.startswith(b"\xef\xbb\xbf") else 0  # UTF-8 byte-order mark from spreadsheet exports
    end = len(data)
    while end > begin and data[end - 1] in b" \t\r\n":
        end -= 1
    if end == begin:
        raise TakeFormatError(path, 1, "empty file (expected a header line)", display=display)
    nl = data.find(b"\n", begin, end)
    head_end, start = (end, end) if nl < 0 else (nl, nl + 1)
    try:
        columns = tuple(c.strip() for c in data[begin:head_end].decode("ascii").strip().split(","))
    except UnicodeDecodeError:
        raise TakeFormatError(path, 1, "header is not plain ASCII text", display=display) from None
    return columns, data, start, end


# ----------------------------------------------------------------------------------------------
# observations.csv
# ----------------------------------------------------------------------------------------------


def _read_observations(
    path: Path,
    frames: int | None,
    bodies: tuple[RigidBody, ...],
    rig: Rig | None,
    nominal: dict[int, float],
    engine: str,
    display: str = OBS_FILE,
) -> tuple[Observations, np.ndarray | None]:
    columns, data, start, end = _read_csv_file(path, display)
    kind = _HEADERS.get(columns)
    if kind is None:
        shown = ",".join(columns)
        options = " or ".join(",".join(h) for h in (PLANE_COLUMNS, PLANE_SIGMA_COLUMNS, READING_COLUMNS))
        raise TakeFormatError(path, 1, f"bad header {shown!r}: expected {options}", display=display)
    if kind == "readings" and rig is None:
        raise TakeFormatError(path, 1, f"raw readings (column u) need {RIG_FILE}, which is missing", display=display)
    csv = _Csv(path, display, columns)
    table = csv.parse(data, start, end, engine)
    ints, floats = table.ints, table.floats
    frame, camera, marker = ints[:, 0], ints[:, 1], ints[:, 2]
    time = floats[:, 0]
    n = ints.shape[0]
    issues: list[tuple[int, str]] = []  # (row, message): the earliest row is reported

    def first(mask: np.ndarray, message) -> None:
        idx = np.flatnonzero(mask)
        if idx.size:
            i = int(idx[0])
            issues.append((i, message(i)))

    first(frame < 0, lambda i: f"negative frame {frame[i]}")
    first(frame >= _MAX_FRAMES, lambda i: f"frame {frame[i]} exceeds the supported maximum {_MAX_FRAMES - 1}")
    if frames is not None:
        first(frame >= frames, lambda i: f"frame {frame[i]} >= frames {frames} ({TAKE_FILE})")
    # a step backwards between rows i-1 and i is reported at row i
    first(np.diff(frame, prepend=frame[:1]) < 0, lambda i: f"frame goes backwards ({frame[i]} after {frame[i - 1]})")
    first(~np.isfinite(time), lambda i: f"non-finite time {float(time[i])!r}")
    with np.errstate(invalid="ignore"):
        back = np.diff(time, prepend=time[:1]) < 0
    first(back, lambda i: f"time goes backwards ({float(time[i])!r} after {float(time[i - 1])!r})")
    if rig is not None:
        first(~np.isin(camera, rig.ids), lambda i: f"unknown camera {camera[i]}")
    known = np.concatenate([b.marker_ids for b in bodies])
    first(~np.isin(marker, known), lambda i: f"unknown marker {marker[i]}")

    readings: np.ndarray | None = None
    if kind == "readings":
        u = floats[:, 1]
        first(~np.isfinite(u), lambda i: f"non-finite reading u {float(u[i])!r}")
        ids = rig.ids
        order = np.argsort(ids)
        ci = order[np.clip(np.searchsorted(ids[order], camera), 0, len(ids) - 1)]  # unknown IDs are reported above
        f_px = np.array([c.focal_length_px for c in rig.cameras])[ci]
        u0_px = np.array([c.principal_point_px for c in rig.cameras])[ci]
        with np.errstate(invalid="ignore", over="ignore"):
            a = (u - u0_px) / f_px  # plane_of normalises (1, 0, −a): a² must stay finite
            off_sensor = np.isfinite(u) & ~np.isfinite(a * a)
        first(off_sensor, lambda i: f"reading u {float(u[i])!r} is too far off the sensor to define a plane")
    else:
        nd = floats[:, 1:5]
        first(~np.all(np.isfinite(nd), axis=1), lambda i: "non-finite plane value (nx, ny, nz, d)")
        with np.errstate(invalid="ignore", over="ignore"):
            norm = np.sqrt(np.einsum("ij,ij->i", nd[:, :3], nd[:, :3]))  # |n|
            big = np.isinf(norm) & np.all(np.isfinite(nd[:, :3]), axis=1)
            if np.any(big):  # |n|² overflowed: |n| = s·|n/s| with s the largest component
                scale = np.max(np.abs(nd[big, :3]), axis=1)
                unit = nd[big, :3] / scale[:, None]
                norm[big] = scale * np.sqrt(np.einsum("ij,ij->i", unit, unit))
        first(norm < _NORMAL_MIN, lambda i: f"zero plane normal (|n| = {norm[i]:.3g})")
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            d_unit = nd[:, 3] / norm  # the offset of the normalised plane, d/|n|
        first(
            np.isinf(d_unit) & np.isfinite(nd[:, 3]) & (norm >= _NORMAL_MIN),
            lambda i: f"plane offset d/|n| overflows (d = {float(nd[i, 3])!r}, |n| = {norm[i]:.3g})",
        )
        if kind == "planes+sigma":
            sig = floats[:, 5]
            with np.errstate(invalid="ignore"):
                bad_sigma = np.isinf(sig) | (sig < 0)
            first(bad_sigma, lambda i: f"sigma must be >= 0 or nan, got {float(sig[i])!r}")

    if issues:
        row, message = min(issues, key=lambda t: t[0])
        raise csv.error(csv.first_line + row, message)
    if table.error is not None:
        raise table.error

    if kind == "readings":
        readings = floats[:, 1].copy()
        normal, offset, sigma = planes_from_readings(rig, camera, readings, nominal)
    else:
        normal = floats[:, 1:4].copy()
        offset = floats[:, 4].copy()
        fix = np.abs(norm - 1.0) > _NORMAL_RENORM_TOL
        if np.any(fix):
            normal[fix] /= norm[fix, None]  # (n, d) ← (n, d) / |n|
            offset[fix] /= norm[fix]
        sigma = floats[:, 5].copy() if kind == "planes+sigma" else np.full(n, np.nan)
    obs = Observations(frame.copy(), time.copy(), camera.copy(), marker.copy(), normal, offset, sigma)
    return obs, readings


def _format_column(values: np.ndarray, repetitive: bool) -> list[str]:
    """Strings of a column: ints with ``str``, floats with the shortest round-trip ``repr``."""
    values = np.ascontiguousarray(values)
    fmt = str if values.dtype.kind in "iu" else repr
    if repetitive and values.shape[0] > 64:
        keys = values.view(np.int64) if values.dtype.kind == "f" else values  # bit patterns: keeps −0.0
        uniq, inv = np.unique(keys, return_inverse=True)
        if uniq.shape[0] * 4 <= values.shape[0]:  # format each distinct value once
            texts = list(map(fmt, uniq.view(values.dtype).tolist()))
            return list(map(texts.__getitem__, inv.reshape(-1).tolist()))
    return list(map(fmt, values.tolist()))


def _write_observations(path: Path, obs: Observations, readings: np.ndarray | None, chunk: int = 1 << 16) -> None:
    if readings is None:
        columns = PLANE_SIGMA_COLUMNS
        data = [
            (obs.frame, True),
            (obs.time, True),
            (obs.camera, True),
            (obs.marker, True),
            (obs.normal[:, 0], False),
            (obs.normal[:, 1], False),
            (obs.normal[:, 2], False),
            (obs.offset, False),
            (obs.sigma, True),
        ]
    else:
        columns = READING_COLUMNS
        data = [(obs.frame, True), (obs.time, True), (obs.camera, True), (obs.marker, True), (readings, False)]
    with open(path, "w", encoding="ascii", newline="\n") as fh:
        fh.write(",".join(columns) + "\n")
        for s in range(0, len(obs), chunk):  # bounded memory: a chunk of rows as text at a time
            cols = [_format_column(a[s : s + chunk], rep) for a, rep in data]
            fh.write("\n".join(map(",".join, zip(*cols, strict=True))))
            fh.write("\n")


# ----------------------------------------------------------------------------------------------
# truth
# ----------------------------------------------------------------------------------------------


def _read_truth(folder: Path, bodies: tuple[RigidBody, ...], n_frames: int, rate: float, start: float) -> dict:
    tdir = folder / TRUTH_DIR
    if not tdir.is_dir():
        return {}
    names = {b.name for b in bodies}
    truth: dict[str, np.ndarray] = {}
    for f in sorted(tdir.glob("*.tum")):
        display = f"{TRUTH_DIR}/{f.name}"
        name = f.stem
        if name not in names:
            raise TakeFormatError(f, None, f"no body named {name!r} in {BODIES_FILE}", display=display)
        times, poses, line_of = read_tum_rows(f, display=display)
        k = np.rint((times - start) * rate).astype(np.int64) if times.size else np.zeros(0, np.int64)
        frame_t = start + k / rate  # t_k = start_time + k / rate_hz
        bad = np.flatnonzero((k < 0) | (k >= n_frames) | (np.abs(times - frame_t) > 0.25 / rate))
        if bad.size:
            i = int(bad[0])
            raise TakeFormatError(
                f,
                line_of(i),
                f"time {float(times[i])!r} matches no frame (within 0.25/rate_hz of a frame time)",
                display=display,
            )
        dup = np.flatnonzero(np.diff(k) == 0)  # times increase, so equal frames are adjacent
        if dup.size:
            i = int(dup[0]) + 1
            raise TakeFormatError(
                f, line_of(i), f"second pose for frame {k[i]} (first on line {line_of(i - 1)})", display=display
            )
        arr = np.full((n_frames, 7), np.nan)
        arr[k] = poses
        truth[name] = arr
    return truth


# ----------------------------------------------------------------------------------------------
# public entry points
# ----------------------------------------------------------------------------------------------


def read_take(folder: str | Path, *, engine: str = "auto") -> Take:
    """Read a take folder (see the module docstring for the format).

    Parameters
    ----------
    folder : the take folder.
    engine : CSV parser: ``auto`` (numba for large files when installed, else numpy), ``numba``,
        ``numpy`` or ``python`` (the line-by-line reference). All give identical results.

    Returns
    -------
    Take with ``truth[name]`` of shape (n_frames, 7) for each ``truth/<name>.tum``.

    Raises
    ------
    TakeFormatError
        The first problem found, naming the file and line.
    """
    return read_take_with_readings(folder, engine=engine)[0]


def read_take_with_readings(folder: str | Path, *, engine: str = "auto") -> tuple[Take, np.ndarray | None]:
    """:func:`read_take`, plus the raw readings ``u`` (N,) (px) of a raw-readings take (None for planes).

    The readings are what :func:`write_take` needs to write the take back in the raw format.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise TakeFormatError(folder, None, "take folder not found")
    head = _read_take_yaml(folder / TAKE_FILE)
    bodies = read_bodies(folder / BODIES_FILE)
    rig, nominal = (None, {})
    if (folder / RIG_FILE).exists():
        rig, nominal = read_rig(folder / RIG_FILE)
    obs, readings = _read_observations(folder / OBS_FILE, head.frames, bodies, rig, nominal, engine)
    n_frames = head.frames if head.frames is not None else (int(obs.frame[-1]) + 1 if len(obs) else 0)
    # frame k is at start_time + k/rate_hz: that must increase in double precision over the whole take
    t_far = max(abs(head.start_time), abs(head.start_time + n_frames / head.rate_hz))
    if not (math.isfinite(t_far) and 1.0 / head.rate_hz > 8.0 * math.ulp(t_far)):
        raise TakeFormatError(
            folder / TAKE_FILE,
            None,
            f"frame times start_time + k/rate_hz do not increase in double precision over {n_frames} frames "
            f"(start_time {head.start_time!r}, rate_hz {head.rate_hz!r})",
            display=TAKE_FILE,
        )
    truth = _read_truth(folder, bodies, n_frames, head.rate_hz, head.start_time)
    try:
        take = Take(head.rate_hz, n_frames, head.start_time, bodies, obs, rig, truth, head.meta)
    except ModelError as exc:  # every rule is checked above; this is a safety net
        raise TakeFormatError(folder, None, str(exc)) from None
    return take, readings


def write_take(
    take: Take,
    folder: str | Path,
    *,
    readings: np.ndarray | None = None,
    nominal_range_m: float | Mapping[int, float] | None = None,
) -> Path:
    """Write ``take`` as a take folder that :func:`read_take` loads back bit-identically.

    Parameters
    ----------
    take : the take.
    folder : created if needed. Files of the format already there are replaced; stale
        ``truth/*.tum`` (bodies without truth now) and a stale ``rig.yaml`` (take without rig) are
        removed, so the folder holds exactly this take.
    readings : (N,) raw readings ``u`` (px) aligned to ``take.observations``. When given the CSV is
        written in the raw format ``frame,time,camera,marker,u`` (needs ``take.rig``); the planes are
        then re-derived on reading, and the sigmas become ``noise_px / f · nominal_range_m``.
        Otherwise the planes format with the ``sigma`` column is written.
    nominal_range_m : per-camera range for the sigma of raw readings (see :func:`write_rig`).

    Returns
    -------
    Path of the folder.

    Raises
    ------
    ValueError
        ``readings`` with a wrong shape, non-finite values, no rig, or planes that do not match them;
        truth for a name that is not a body; a truth array not of shape (n_frames, 7).
    """
    folder = Path(folder)
    obs = take.observations
    unknown = sorted(set(take.truth) - {b.name for b in take.bodies})
    if unknown:
        raise ValueError(f"write_take: truth for {unknown[0]!r}, which is not a body of the take")
    if readings is not None:
        readings = np.asarray(readings, dtype=float).reshape(-1)
        if readings.shape[0] != len(obs):
            raise ValueError(f"write_take: {readings.shape[0]} readings for {len(obs)} observations")
        if take.rig is None:
            raise ValueError("write_take: raw readings need take.rig")
        if not np.all(np.isfinite(readings)):
            raise ValueError("write_take: non-finite reading")
        n, d, _ = planes_from_readings(take.rig, obs.camera, readings, nominal_range_m)
        if len(obs) and (np.max(np.abs(n - obs.normal)) > 1e-9 or np.max(np.abs(d - obs.offset)) > 1e-9):
            raise ValueError("write_take: readings do not reproduce take.observations' planes (misaligned?)")
    folder.mkdir(parents=True, exist_ok=True)
    write_take_yaml(take, folder / TAKE_FILE)
    write_bodies(take.bodies, folder / BODIES_FILE)
    if take.rig is not None:
        write_rig(take.rig, folder / RIG_FILE, nominal_range_m)
    elif (folder / RIG_FILE).exists():
        (folder / RIG_FILE).unlink()
    _write_observations(folder / OBS_FILE, obs, readings)
    tdir = folder / TRUTH_DIR
    if tdir.is_dir():
        for f in tdir.glob("*.tum"):
            if f.stem not in take.truth:
                f.unlink()
    times = take.frame_times
    for name, arr in take.truth.items():
        arr = np.asarray(arr, dtype=float)
        if arr.shape != (take.n_frames, 7):
            raise ValueError(f"write_take: truth[{name!r}] has shape {arr.shape}, expected ({take.n_frames}, 7)")
        have = np.all(np.isfinite(arr), axis=1)  # rows with any NaN are "no truth" and are not written
        write_tum(tdir / f"{name}.tum", times[have], arr[have])
    return folder
