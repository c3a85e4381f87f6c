"""Files of marker tracking without a rigid body: the take (no ``bodies.yaml`` needed) and the result.

Result folder (``DIR``) of ``graphmocap track TAKE --points``
------------------------------------------------------------
``points.csv``
    One row per frame and marker (every frame, sorted by frame then marker), header
    ``frame,time,marker,x,y,z,status,planes_used,planes_rejected,std_x,std_y,std_z``: world position (m),
    status ``solved|predicted|failed``, the planes kept and dropped in that frame, the standard deviations of
    x, y, z (m). Unknown values (failed frames) are empty fields. Floats are repr-exact, so
    :func:`read_points_result` loads the tracks back bit-identically.
``points.realtime.csv``
    fixed-lag only: the zero-latency output in the same layout.
``points.c3d``
    The positions as C3D points labelled ``M<id>`` (mm; a frame without an estimate is a missing point:
    coordinates 0 and residual −1, which readers such as ezc3d return as NaN); the lagged output for fixed-lag.
``result.json``
    ``format`` (``graphmocap-points``), ``method``, ``seconds``, ``rate_hz``, ``frames``, ``start_time``,
    ``markers``, per marker the status counts and the reasons of the frames that are not ``solved``, and ``info``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from graphmocap.core.model import ModelError, Take
from graphmocap.io.errors import TakeFormatError
from graphmocap.io.schema import BODIES_FILE, RIG_FILE, read_bodies, read_rig
from graphmocap.io.take_io import OBS_FILE, TAKE_FILE, _read_observations, _read_truth, read_take_yaml
from graphmocap.io.yaml_doc import to_plain
from graphmocap.points.result import POINT_STATUSES, PointsResult, PointTrack

__all__ = [
    "POINT_COLUMNS",
    "POINTS_CSV",
    "POINTS_REALTIME_CSV",
    "POINTS_C3D",
    "POINTS_JSON",
    "read_points_take",
    "write_points_csv",
    "read_points_csv",
    "write_points_result",
    "read_points_result",
    "is_points_result",
    "read_points_settings",
]

POINT_COLUMNS = (
    "frame",
    "time",
    "marker",
    "x",
    "y",
    "z",
    "status",
    "planes_used",
    "planes_rejected",
    "std_x",
    "std_y",
    "std_z",
)
POINTS_CSV = "points.csv"
POINTS_REALTIME_CSV = "points.realtime.csv"
POINTS_C3D = "points.c3d"
POINTS_JSON = "result.json"
_FORMAT = "graphmocap-points"


def read_points_take(folder: str | Path, *, engine: str = "auto") -> Take:
    """Read a take folder for marker tracking: ``take.yaml``, ``observations.csv``, optional ``rig.yaml``
    (needed for raw readings) and optional ``bodies.yaml`` (+ ``truth/<body>.tum``, the marker truth of
    :func:`graphmocap.points.truth.marker_truth`). Any marker ID is accepted, also one on no body.

    Raises
    ------
    TakeFormatError
        The first problem found, naming the file and line (as :func:`graphmocap.io.take_io.read_take`).
    """
    return read_points_take_with_readings(folder, engine=engine)[0]


def read_points_take_with_readings(folder: str | Path, *, engine: str = "auto") -> tuple[Take, np.ndarray | None]:
    """:func:`read_points_take`, plus the raw readings ``u`` (N,) of a raw-readings take (None for planes), as
    :func:`graphmocap.io.take_io.read_take_with_readings` (what ``replay`` needs for a take without bodies)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise TakeFormatError(folder, None, "take folder not found")
    head = read_take_yaml(folder / TAKE_FILE)
    bodies = read_bodies(folder / BODIES_FILE) if (folder / BODIES_FILE).exists() else ()
    rig, nominal = (None, {})
    if (folder / RIG_FILE).exists():
        rig, nominal = read_rig(folder / RIG_FILE)
    obs, readings = _read_observations(folder / OBS_FILE, head.frames, None, rig, nominal, engine)
    n_frames = head.frames if head.frames is not None else (int(obs.frame[-1]) + 1 if len(obs) else 0)
    t_far = max(abs(head.start_time), abs(head.start_time + n_frames / head.rate_hz))
    if not (math.isfinite(t_far) and 1.0 / head.rate_hz > 8.0 * math.ulp(t_far)):
        raise TakeFormatError(
            folder / TAKE_FILE, None, "frame times start_time + k/rate_hz do not increase in double precision"
        )
    truth = _read_truth(folder, bodies, n_frames, head.rate_hz, head.start_time) if bodies else {}
    try:
        return Take(head.rate_hz, n_frames, head.start_time, bodies, obs, rig, truth, head.meta), readings
    except ModelError as exc:
        raise TakeFormatError(folder, None, str(exc)) from None


def _text(values: np.ndarray) -> list[str]:
    v = np.asarray(values)
    if v.dtype.kind in "iu":
        return [str(x) for x in v.tolist()]
    if v.dtype.kind in "US":
        return [str(x) for x in v.tolist()]
    return ["" if x != x else repr(x) for x in v.astype(float).tolist()]


def write_points_csv(path: str | Path, result: PointsResult, *, realtime: bool = False) -> Path:
    """Write ``points.csv`` (or, with ``realtime``, the fixed-lag zero-latency output) of ``result``."""
    path = Path(path)
    markers = result.markers
    if not markers:
        path.write_text(",".join(POINT_COLUMNS) + "\n", encoding="ascii")
        return path
    F = result.tracks[markers[0]].n_frames
    M = len(markers)
    tr = [result.tracks[m] for m in markers]
    if realtime:
        pos = np.stack([t.extra["realtime_position"] for t in tr], 1)
        std = np.stack([t.extra["realtime_std"] for t in tr], 1)
        status = np.stack([t.extra["realtime_status"] for t in tr], 1)
    else:
        pos = np.stack([t.position for t in tr], 1)  # (F, M, 3)
        std = np.stack([t.std for t in tr], 1)
        status = np.stack([t.status for t in tr], 1)
    cols = [
        _text(np.repeat(np.arange(F), M)),
        _text(np.repeat(tr[0].time, M)),
        _text(np.tile(np.asarray(markers, np.int64), F)),
        *(_text(pos[:, :, a].reshape(-1)) for a in range(3)),
        _text(status.reshape(-1)),
        _text(np.stack([t.planes_used for t in tr], 1).reshape(-1)),
        _text(np.stack([t.planes_rejected for t in tr], 1).reshape(-1)),
        *(_text(std[:, :, a].reshape(-1)) for a in range(3)),
    ]
    with open(path, "w", encoding="ascii", newline="\n") as fh:
        fh.write(",".join(POINT_COLUMNS) + "\n")
        fh.write("\n".join(map(",".join, zip(*cols, strict=True))))
        fh.write("\n")
    return path


def read_points_csv(path: str | Path, *, display: str | None = None) -> dict[int, PointTrack]:
    """Tracks of a ``points.csv`` (marker → :class:`PointTrack`, ``reason`` empty).

    Raises
    ------
    TakeFormatError
        Bad header, a bad value, or frames/markers that do not form a full grid, naming the file and line.
    """
    path = Path(path)
    display = display or path.name
    lines = path.read_text(encoding="ascii").splitlines()
    if not lines or tuple(lines[0].split(",")) != POINT_COLUMNS:
        raise TakeFormatError(path, 1, f"bad header: expected {','.join(POINT_COLUMNS)}", display=display)
    rows: list[list[str]] = []
    for i, line in enumerate(lines[1:], start=2):
        parts = line.split(",")
        if len(parts) != len(POINT_COLUMNS):
            raise TakeFormatError(path, i, f"expected {len(POINT_COLUMNS)} fields, got {len(parts)}", display=display)
        if parts[6] not in POINT_STATUSES:
            raise TakeFormatError(path, i, f"unknown status {parts[6]!r}", display=display)
        rows.append(parts)

    def col(j: int, kind: type, lo: int = 0) -> np.ndarray:
        out = []
        for i, r in enumerate(rows):
            try:
                out.append(kind(r[j]) if r[j] != "" else (math.nan if kind is float else 0))
            except ValueError:
                raise TakeFormatError(path, i + 2, f"bad {POINT_COLUMNS[j]} value {r[j]!r}", display=display) from None
        return np.array(out, dtype=float if kind is float else np.int64)

    frame, marker = col(0, int), col(2, int)
    markers = sorted(set(marker.tolist()))
    M = len(markers)
    F = len(rows) // M if M else 0
    want_f = np.repeat(np.arange(F), M)
    want_m = np.tile(np.asarray(markers, np.int64), F)
    if len(rows) != F * M or not (np.array_equal(frame, want_f) and np.array_equal(marker, want_m)):
        bad = (
            int(np.flatnonzero((frame != want_f[: len(frame)]) | (marker != want_m[: len(marker)]))[0])
            if F * M == len(rows)
            else len(rows) - 1
        )
        raise TakeFormatError(
            path, bad + 2, "rows must list every marker of every frame, by frame then marker", display=display
        )
    time = col(1, float)
    xyz = np.stack([col(3 + a, float) for a in range(3)], 1).reshape(F, M, 3)
    std = np.stack([col(9 + a, float) for a in range(3)], 1).reshape(F, M, 3)
    used, rej = col(7, int).reshape(F, M), col(8, int).reshape(F, M)
    status = np.array([r[6] for r in rows], dtype="<U9").reshape(F, M)
    t = time.reshape(F, M)[:, 0] if M else np.zeros(0)
    return {
        m: PointTrack(
            m,
            t.copy(),
            xyz[:, j].copy(),
            status[:, j].copy(),
            used[:, j].copy(),
            rej[:, j].copy(),
            std[:, j].copy(),
            np.full(F, "", dtype="<U64"),
        )
        for j, m in enumerate(markers)
    }


def _counts(values: np.ndarray) -> dict[str, int]:
    u, c = np.unique(values, return_counts=True)
    return {str(k): int(n) for k, n in zip(u.tolist(), c.tolist(), strict=True) if str(k)}


def write_points_result(result: PointsResult, out_dir: str | Path, take: Take) -> Path:
    """Write ``points.csv`` (+ ``points.realtime.csv`` for fixed-lag), ``points.c3d`` and ``result.json``."""
    from graphmocap.io.export import write_c3d

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_points_csv(out / POINTS_CSV, result)
    markers = result.markers
    has_rt = bool(markers) and all("realtime_position" in result.tracks[m].extra for m in markers)
    if has_rt:
        write_points_csv(out / POINTS_REALTIME_CSV, result, realtime=True)
    elif (out / POINTS_REALTIME_CSV).exists():
        (out / POINTS_REALTIME_CSV).unlink()
    if markers:
        pts = np.stack([result.tracks[m].position for m in markers], 1)  # (F, M, 3)
        write_c3d(out / POINTS_C3D, [f"M{m}" for m in markers], pts, take.rate_hz)
    doc = {
        "format": _FORMAT,
        "version": 1,
        "method": result.method,
        "seconds": result.seconds if math.isfinite(result.seconds) else None,
        "rate_hz": float(take.rate_hz),
        "frames": int(take.n_frames),
        "start_time": float(take.start_time),
        "markers": [int(m) for m in markers],
        "status_counts": {str(m): _counts(result.tracks[m].status) for m in markers},
        "reasons": {str(m): _counts(result.tracks[m].reason) for m in markers},
        "info": to_plain(result.info, json_safe=True),
    }
    (out / POINTS_JSON).write_text(json.dumps(doc, indent=1, allow_nan=False, default=str) + "\n", encoding="utf-8")
    return out


def read_points_result(out_dir: str | Path) -> PointsResult:
    """The :class:`PointsResult` of a folder written by :func:`write_points_result` (realtime output in
    ``extra`` when ``points.realtime.csv`` exists)."""
    out = Path(out_dir)
    jpath = out / POINTS_JSON
    if not jpath.exists():
        raise TakeFormatError(jpath, None, "no result.json: not a result folder")
    try:
        doc = json.loads(jpath.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise TakeFormatError(jpath, exc.lineno, f"invalid JSON ({exc.msg})") from None
    if doc.get("format") != _FORMAT:
        raise TakeFormatError(
            jpath, None, f"not a points result (format {doc.get('format')!r}); use the bodies' reader"
        )
    tracks = read_points_csv(out / POINTS_CSV)
    rt = out / POINTS_REALTIME_CSV
    if rt.exists():
        rtt = read_points_csv(rt)
        for m, t in tracks.items():
            if m in rtt:
                t.extra = {
                    "realtime_position": rtt[m].position,
                    "realtime_std": rtt[m].std,
                    "realtime_status": rtt[m].status,
                }
    secs = doc.get("seconds")
    return PointsResult(
        doc.get("method", "?"), tracks, float("nan") if secs is None else float(secs), doc.get("info") or {}
    )


def is_points_result(out_dir: str | Path) -> bool:
    """True when ``out_dir/result.json`` is a points result."""
    try:
        return json.loads((Path(out_dir) / POINTS_JSON).read_text(encoding="utf-8")).get("format") == _FORMAT
    except (OSError, ValueError):
        return False


#: ``points:`` settings that must not be negative but may be 0 (the rest of the numbers must be > 0)
_NONNEG = ("filter_floor_m", "prior_gate", "flag_weight", "gap_q_window_s")
_INT_MIN = {"min_planes": 3, "filter_passes": 0, "irls_iterations": 1, "update_iterations": 0}


def read_points_settings(path: str | Path) -> dict:
    """The ``points:`` section of a solver settings YAML, checked: ``file:line: message`` errors.

    Every key is a :class:`~graphmocap.points.config.PointsConfig` field; numbers (numeric strings such as
    ``1e-3`` included, which YAML 1.1 reads as text) must be finite and positive (``filter_floor_m``,
    ``prior_gate``, ``flag_weight``: >= 0), integers integers, ``weighted`` a boolean, ``kernel`` one of
    :data:`~graphmocap.points.config.KERNELS`, ``q`` a positive number or ``auto``.

    Returns
    -------
    dict of the section's values as :class:`PointsConfig` takes them ({} without a ``points:`` section).
    """
    from dataclasses import fields

    from graphmocap.io.yaml_doc import YamlDoc, YMap, kind_of
    from graphmocap.points.config import KERNELS, PointsConfig

    p = Path(path)
    doc = YamlDoc(p, str(path))
    top = doc.load()
    if top.get("points") is None:
        return {}
    m = doc.mapping(top, "points")
    assert isinstance(m, YMap)
    defaults = {f.name: f.default for f in fields(PointsConfig)}
    doc.keys(m, "points: ", (), tuple(defaults))
    out: dict = {}
    for key, v in m.items():
        line, what, default = m.lines[key], f"points.{key}", defaults[key]
        if key == "q":
            out[key] = "auto" if v == "auto" else doc.as_number(v, line, f"{what} (a number or auto)", positive=True)
        elif key == "kernel":
            if v not in KERNELS:
                doc.fail(line, f"{what} must be one of {', '.join(KERNELS)}, got {v!r}")
            out[key] = v
        elif isinstance(default, bool):
            if not isinstance(v, bool):
                doc.fail(line, f"{what} must be true or false, got {kind_of(v)}")
            out[key] = v
        elif isinstance(default, int):
            out[key] = doc.as_integer(v, line, what, min_value=_INT_MIN.get(key))
        else:
            out[key] = doc.as_number(v, line, what, positive=key not in _NONNEG, nonneg=key in _NONNEG)
    try:
        PointsConfig.from_dict(out)
    except ValueError as exc:
        doc.fail(m.line, f"points: {exc}")
    return out
