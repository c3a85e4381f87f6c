"""Read and write takes: a take is a folder of small YAML files plus one CSV of plane observations.

Folder layout
-------------
``take.yaml``
    ``rate_hz`` (frame rate, required, > 0), ``frames`` (frame count, optional, default: last observed
    frame + 1), ``start_time`` (seconds, default 0), ``meta`` (optional free-form mapping, kept in
    :attr:`Take.meta`). Frame ``k`` is at ``start_time + k / rate_hz``; these times must increase in
    double precision over the whole take, and a take has at most 10**8 frames.
``bodies.yaml``
    The bodies and their markers (schema: :mod:`graphmocap.io.schema`).
``rig.yaml`` (needed for raw readings, optional for planes)
    The cameras (schema: :mod:`graphmocap.io.schema`).
``observations.csv``
    One row per plane, rows ordered by frame (``frame`` and ``time`` non-decreasing). Header either
    ``frame,time,camera,marker,nx,ny,nz,d`` — world planes ``n·p = d`` (metres) — optionally with a
    ninth column ``sigma`` (our extension: the plane-distance sigma in metres, ``nan`` = unknown, 0
    allowed for noise-free data), or ``frame,time,camera,marker,u`` — raw readings in pixels, turned
    into planes with :meth:`LinearCamera.plane_of` of the camera in ``rig.yaml``. ``frame`` is the
    integer frame index, ``time`` the moment that plane was measured (s). A frame without rows is still
    a frame.
``reference/<body>.tum`` (optional)
    Another system's poses of the body (e.g. a libsurvive recording's own solution), TUM lines; read only
    by :func:`read_reference` for comparisons (``compare``, ``evaluate``), never by :func:`read_take`.
``truth/<body>.tum`` (optional)
    TUM lines ``time tx ty tz qx qy qz qw`` (body → world, ``x_world = R x_body + t``). Each line is
    matched to the nearest frame time within ``0.25 / rate_hz``; frames without a line get NaN rows.

Sigma of raw readings (an approximation)
----------------------------------------
Every reading of camera ``c`` gets ``sigma = noise_px / f · nominal_range_m``
(:func:`graphmocap.core.readings.planes_from_readings`).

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
The CSV is parsed in one pass over the bytes (:mod:`graphmocap.io.fast_csv`: a compiled exact
tokenizer with numba, else ``numpy.loadtxt``, else line by line). Validation is vectorised. Writing
formats column by column with Python's shortest round-trip ``repr``.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from graphmocap.core.model import ModelError, Observations, Rig, RigidBody, Take
from graphmocap.core.readings import planes_from_readings
from graphmocap.io.errors import TakeFormatError
from graphmocap.io.fast_csv import CsvParser, read_csv_file
from graphmocap.io.schema import BODIES_FILE, RIG_FILE, read_bodies, read_rig, write_bodies, write_rig
from graphmocap.io.tum import read_tum, read_tum_rows, write_tum
from graphmocap.io.yaml_doc import YamlDoc, dump_yaml, plain_yaml, to_plain

__all__ = [
    "read_take",
    "read_take_with_readings",
    "read_reference",
    "write_take",
    "read_take_yaml",
    "write_take_yaml",
    "TakeHeader",
    "TAKE_FILE",
    "BODIES_FILE",
    "RIG_FILE",
    "OBS_FILE",
    "PLANE_COLUMNS",
    "PLANE_SIGMA_COLUMNS",
    "READING_COLUMNS",
]

TAKE_FILE = "take.yaml"
OBS_FILE = "observations.csv"
TRUTH_DIR = "truth"
REFERENCE_DIR = "reference"

PLANE_COLUMNS = ("frame", "time", "camera", "marker", "nx", "ny", "nz", "d")
PLANE_SIGMA_COLUMNS = PLANE_COLUMNS + ("sigma",)
READING_COLUMNS = ("frame", "time", "camera", "marker", "u")
_HEADERS = {PLANE_COLUMNS: "planes", PLANE_SIGMA_COLUMNS: "planes+sigma", READING_COLUMNS: "readings"}
_INT_COLUMNS = {"frame", "camera", "marker"}

_NORMAL_MIN = 1e-9  # |n| below this is no plane
_NORMAL_RENORM_TOL = 1e-12  # | |n| - 1 | above this: rescale (n, d)
_MAX_FRAMES = 10**8  # ~93 h at 300 Hz; a larger frame index is corruption, and (F, 7) arrays would not fit in memory


# ----------------------------------------------------------------------------------------------
# take.yaml
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TakeHeader:
    """The contents of ``take.yaml``: rate (Hz), frame count (None: from the observations), start time (s), meta."""

    rate_hz: float
    frames: int | None
    start_time: float
    meta: dict


def read_take_yaml(path: Path, display: str = TAKE_FILE) -> TakeHeader:
    """Read and validate ``take.yaml`` (errors name ``display`` and the line)."""
    doc = YamlDoc(path, display)
    m = doc.load()
    doc.keys(m, "", ("rate_hz",), ("frames", "start_time", "meta"))
    rate = doc.number(m, "rate_hz", positive=True)
    frames = doc.integer(m, "frames", default=None, min_value=0)
    if frames is not None and frames > _MAX_FRAMES:
        doc.fail(m.lines["frames"], f"frames {frames} exceeds the supported maximum {_MAX_FRAMES}")
    start = doc.number(m, "start_time", default=0.0)
    meta: dict = {}
    if "meta" in m and m["meta"] is not None:
        meta = plain_yaml(doc.mapping(m, "meta"))
    return TakeHeader(rate, frames, start, meta)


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
    dump_yaml(_take_yaml_doc(take), Path(path))


# ----------------------------------------------------------------------------------------------
# observations.csv
# ----------------------------------------------------------------------------------------------


def _read_observations(
    path: Path,
    frames: int | None,
    bodies: tuple[RigidBody, ...] | None,
    rig: Rig | None,
    nominal: dict[int, float],
    engine: str,
    display: str = OBS_FILE,
) -> tuple[Observations, np.ndarray | None]:
    columns, data, start, end = read_csv_file(path, display)
    kind = _HEADERS.get(columns)
    if kind is None:
        shown = ",".join(columns)
        options = " or ".join(",".join(h) for h in (PLANE_COLUMNS, PLANE_SIGMA_COLUMNS, READING_COLUMNS))
        raise TakeFormatError(path, 1, f"bad header {shown!r}: expected {options}", display=display)
    if kind == "readings" and rig is None:
        raise TakeFormatError(path, 1, f"raw readings (column u) need {RIG_FILE}, which is missing", display=display)
    csv = CsvParser(path, display, columns, _INT_COLUMNS)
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
    if bodies is not None:  # None: any marker ID (points tracking, graphmocap.io.points_io)
        known = np.concatenate([b.marker_ids for b in bodies])
        first(~np.isin(marker, known), lambda i: f"unknown marker {marker[i]}")

    readings: np.ndarray | None = None
    if kind == "readings":
        u = floats[:, 1]
        first(~np.isfinite(u), lambda i: f"non-finite reading u {float(u[i])!r}")
        ids = rig.ids
        order = np.argsort(ids)
        ci = order[np.clip(np.searchsorted(ids[order], camera), 0, len(ids) - 1)]  # unknown IDs are reported above
        # a camera kind without pixel intrinsics (projective: the plane p₁ − u·p₂; lighthouse: angles) is checked
        # with f = 1, u0 = 0
        f_px = np.array([getattr(c, "focal_length_px", 1.0) for c in rig.cameras])[ci]
        u0_px = np.array([getattr(c, "principal_point_px", 0.0) for c in rig.cameras])[ci]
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
    obs = Observations(frame.copy(), time.copy(), camera.copy(), marker.copy(), normal, offset, sigma, readings)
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


def read_reference(folder: str | Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The take's ``reference/<body>.tum`` files: another system's poses of its bodies (e.g. libsurvive's),
    for comparison only — :func:`read_take` does not read them, so no tracker sees them.

    Returns
    -------
    body name → (times (P,) s, poses (P, 7) ``[tx, ty, tz, qx, qy, qz, qw]``); empty without the folder.
    """
    rdir = Path(folder) / REFERENCE_DIR
    if not rdir.is_dir():
        return {}
    return {f.stem: read_tum(f, display=f"{REFERENCE_DIR}/{f.name}") for f in sorted(rdir.glob("*.tum"))}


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

    The readings (also in ``take.observations.reading``) are what :func:`write_take` needs to write the
    take back in the raw format.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise TakeFormatError(folder, None, "take folder not found")
    head = read_take_yaml(folder / TAKE_FILE)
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
