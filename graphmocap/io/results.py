"""Write and read tracking results (:class:`~graphmocap.core.result.TrackResult`) as a self-contained folder.

Folder layout (``DIR``)
-----------------------
``<body>.tum``
    TUM lines ``time tx ty tz qx qy qz qw`` at the frame times, one per frame with an estimate
    (status other than ``failed``). Readable by evo.
``<body>.csv``
    Every frame, header
    ``frame,time,tx,ty,tz,qx,qy,qz,qw,status,planes_used,planes_rejected,residual_rms_m,iterations``,
    then ``std_rx,std_ry,std_rz,std_tx,std_ty,std_tz`` (rad, m; body-frame tangent ``[ω, v]``) when
    the track has standard deviations, then ``flagged``: the planes flagged as outliers in that frame
    as ``camera:marker`` separated by ``;`` (empty when none). Unknown values (NaN) are empty fields —
    so failed frames have empty pose fields. Floats are repr-exact: the CSV is the record that
    :func:`read_result` loads back bit-identically.
``<body>.realtime.tum``
    Only when the track's ``extra`` holds ``realtime_position`` (F, 3) and ``realtime_quat`` (F, 4)
    (the fixed-lag smoother's zero-latency output): its finite rows.
``take.yaml``, ``bodies.yaml`` (and ``rig.yaml`` when the take has a rig)
    Written from the :class:`Take` object, so in-memory takes work and the folder stands alone.
``result.json``
    ``method``, ``seconds`` (``null`` when unknown), ``info`` (its JSON-representable subset;
    non-finite numbers become ``null``), and ``bodies``, the tracks in the folder.

Not stored: ``covariance`` (only its square-root diagonal ``std``) and ``extra`` arrays other than the
real-time output.
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path

import numpy as np

from graphmocap.core.model import Observations, RigidBody, Take
from graphmocap.core.result import STATUSES, BodyTrack, TrackResult
from graphmocap.io.errors import TakeFormatError
from graphmocap.io.schema import BODIES_FILE, RIG_FILE, read_bodies, write_bodies, write_rig
from graphmocap.io.take_io import TAKE_FILE, read_take_yaml, write_take_yaml
from graphmocap.io.tum import TUM_HEADER, read_tum_rows, tum_lines
from graphmocap.io.yaml_doc import to_plain

__all__ = ["write_result", "read_result", "ResultAppender", "RESULT_COLUMNS", "STD_COLUMNS", "RESULT_JSON"]

RESULT_JSON = "result.json"
RESULT_COLUMNS = (
    "frame",
    "time",
    "tx",
    "ty",
    "tz",
    "qx",
    "qy",
    "qz",
    "qw",
    "status",
    "planes_used",
    "planes_rejected",
    "residual_rms_m",
    "iterations",
)
STD_COLUMNS = ("std_rx", "std_ry", "std_rz", "std_tx", "std_ty", "std_tz")
FLAGGED_COLUMN = "flagged"
_FORMAT = "graphmocap-result"
_VERSION = 1


def write_result(result: TrackResult, out_dir: str | Path, take: Take) -> Path:
    """Write ``result`` (a run over ``take``) into the folder ``out_dir`` (created if needed).

    Parameters
    ----------
    result : the tracks, one :class:`BodyTrack` per body, every frame present.
    out_dir : destination folder; files of the same names are replaced.
    take : the take the result belongs to (its ``take.yaml``, ``bodies.yaml`` and rig are written).

    Returns
    -------
    Path of the folder.

    Raises
    ------
    ValueError
        A track's arrays disagree in length, or a flagged plane names a frame outside the track.
    """
    for name, track in result.tracks.items():  # check everything before writing anything
        _check_track(name, track)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_take_yaml(take, out / TAKE_FILE)
    write_bodies(take.bodies, out / BODIES_FILE)
    if take.rig is not None:
        write_rig(take.rig, out / RIG_FILE)
    for name, track in result.tracks.items():
        _write_track_csv(out / f"{name}.csv", track)
        lagged, realtime = _tum_rows(track)
        (out / f"{name}.tum").write_text(TUM_HEADER + "\n" + lagged, encoding="ascii")
        if realtime is not None:
            (out / f"{name}.realtime.tum").write_text(TUM_HEADER + "\n" + realtime, encoding="ascii")
    text = _result_doc(result.method, float(result.seconds), list(result.tracks), result.info)
    (out / RESULT_JSON).write_text(text, encoding="utf-8")
    return out


def read_result(out_dir: str | Path) -> tuple[TrackResult, tuple[RigidBody, ...], float, float]:
    """Read a folder written by :func:`write_result`.

    Returns
    -------
    result : TrackResult (``covariance`` None; ``extra`` holds ``realtime_position`` (F, 3) and
        ``realtime_quat`` (F, 4), NaN where absent, when ``<body>.realtime.tum`` exists)
    bodies : tuple of RigidBody from ``bodies.yaml``
    rate_hz : float, frame rate from ``take.yaml``
    start_time : float, seconds, from ``take.yaml``

    Raises
    ------
    TakeFormatError
        A missing or malformed file, naming the file and line.
    """
    out = Path(out_dir)
    doc = _read_json(out / RESULT_JSON)
    head = read_take_yaml(out / TAKE_FILE)
    bodies = read_bodies(out / BODIES_FILE)
    tracks: dict[str, BodyTrack] = {}
    for name in doc["bodies"]:
        track = _read_track_csv(out / f"{name}.csv", name, f"{name}.csv")
        rt_file = out / f"{name}.realtime.tum"
        if rt_file.exists():
            _read_realtime(rt_file, track, head.rate_hz)
        tracks[name] = track
    seconds = doc["seconds"]
    result = TrackResult(
        method=doc["method"],
        tracks=tracks,
        seconds=float("nan") if seconds is None else float(seconds),
        info=doc["info"],
    )
    return result, bodies, head.rate_hz, head.start_time


# ----------------------------------------------------------------------------------------------
# writing
# ----------------------------------------------------------------------------------------------


def _check_track(name: str, t: BodyTrack) -> None:
    n = t.n_frames
    shapes = {
        "position": (np.shape(t.position), (n, 3)),
        "quat": (np.shape(t.quat), (n, 4)),
        "status": (np.shape(t.status), (n,)),
        "planes_used": (np.shape(t.planes_used), (n,)),
        "planes_rejected": (np.shape(t.planes_rejected), (n,)),
        "residual_rms_m": (np.shape(t.residual_rms_m), (n,)),
        "iterations": (np.shape(t.iterations), (n,)),
    }
    if t.std is not None:
        shapes["std"] = (np.shape(t.std), (n, 6))
    for field, (got, want) in shapes.items():
        if tuple(got) != want:
            raise ValueError(f"write_result: track {name!r}: {field} has shape {tuple(got)}, expected {want}")
    bad = [str(s) for s in np.unique(t.status) if s not in STATUSES]
    if bad:
        raise ValueError(f"write_result: track {name!r}: unknown status {bad[0]!r} (allowed: {', '.join(STATUSES)})")
    for f, _, _ in t.flagged:
        if not 0 <= int(f) < n:
            raise ValueError(f"write_result: track {name!r}: flagged plane in frame {int(f)}, track has {n} frames")
    rt_p = t.extra.get("realtime_position")
    rt_q = t.extra.get("realtime_quat")
    if rt_p is not None and rt_q is not None and (np.shape(rt_p) != (n, 3) or np.shape(rt_q) != (n, 4)):
        raise ValueError(
            f"write_result: track {name!r}: realtime output shapes {np.shape(rt_p)}, {np.shape(rt_q)}, "
            f"expected ({n}, 3), ({n}, 4)"
        )


def _float_texts(values: np.ndarray) -> list[str]:
    """repr-exact texts, NaN as the empty string."""
    return ["" if x != x else repr(x) for x in np.asarray(values, dtype=float).tolist()]


def _concat_tracks(chunks: list[BodyTrack]) -> BodyTrack:
    """Consecutive row blocks of one body as one track: what :func:`_csv_rows` and :func:`_tum_rows` read
    (``flagged`` renumbered from the first block's first row; the real-time output where every block has it)."""
    if len(chunks) == 1:
        return chunks[0]
    first = chunks[0]
    out = BodyTrack(
        body=first.body,
        time=np.concatenate([c.time for c in chunks]),
        position=np.concatenate([c.position for c in chunks]),
        quat=np.concatenate([c.quat for c in chunks]),
        status=np.concatenate([np.asarray(c.status) for c in chunks]),
        planes_used=np.concatenate([c.planes_used for c in chunks]),
        planes_rejected=np.concatenate([c.planes_rejected for c in chunks]),
        residual_rms_m=np.concatenate([c.residual_rms_m for c in chunks]),
        iterations=np.concatenate([c.iterations for c in chunks]),
        std=np.concatenate([c.std for c in chunks]) if all(c.std is not None for c in chunks) else None,
    )
    offset = 0
    for c in chunks:
        out.flagged.extend((int(f) + offset, cam, marker) for f, cam, marker in c.flagged)
        offset += c.n_frames
    for key in ("realtime_position", "realtime_quat"):
        if all(c.extra.get(key) is not None for c in chunks):
            out.extra[key] = np.concatenate([np.asarray(c.extra[key], float) for c in chunks])
    return out


def _csv_header(t: BodyTrack) -> str:
    return ",".join(list(RESULT_COLUMNS) + (list(STD_COLUMNS) if t.std is not None else []) + [FLAGGED_COLUMN]) + "\n"


def _csv_rows(t: BodyTrack, first_frame: int = 0) -> str:
    """The CSV lines of every row of ``t`` (row ``i`` is frame ``first_frame + i``), each ending in a newline.

    ``t.flagged`` frames are numbered within ``t`` (0 = its first row).
    """
    n = t.n_frames
    flagged: dict[int, list[str]] = {}
    for f, cam, marker in t.flagged:
        flagged.setdefault(int(f), []).append(f"{int(cam)}:{int(marker)}")
    cols: list[list[str]] = [list(map(str, range(first_frame, first_frame + n))), _float_texts(t.time)]
    cols += [_float_texts(t.position[:, j]) for j in range(3)]
    cols += [_float_texts(t.quat[:, j]) for j in range(4)]
    cols.append([str(s) for s in np.asarray(t.status).tolist()])
    cols.append(list(map(str, np.asarray(t.planes_used, dtype=np.int64).tolist())))
    cols.append(list(map(str, np.asarray(t.planes_rejected, dtype=np.int64).tolist())))
    cols.append(_float_texts(t.residual_rms_m))
    cols.append(list(map(str, np.asarray(t.iterations, dtype=np.int64).tolist())))
    if t.std is not None:
        cols += [_float_texts(np.asarray(t.std)[:, j]) for j in range(6)]
    cols.append([";".join(flagged.get(k, ())) for k in range(n)])
    return "".join(line + "\n" for line in map(",".join, zip(*cols, strict=True)))


def _write_track_csv(path: Path, t: BodyTrack) -> None:
    path.write_text(_csv_header(t) + _csv_rows(t), encoding="ascii")


def _tum_rows(track: BodyTrack) -> tuple[str, str | None]:
    """TUM lines of the frames with a pose, and of the real-time output (None when the track has none)."""
    valid = track.valid & np.all(np.isfinite(track.position), axis=1) & np.all(np.isfinite(track.quat), axis=1)
    lagged = tum_lines(track.time[valid], np.hstack([track.position, track.quat])[valid])
    rt_p = track.extra.get("realtime_position")
    rt_q = track.extra.get("realtime_quat")
    if rt_p is None or rt_q is None:
        return lagged, None
    rt = np.hstack([np.asarray(rt_p, float), np.asarray(rt_q, float)])
    have = np.all(np.isfinite(rt), axis=1)
    return lagged, tum_lines(track.time[have], rt[have])


def _result_doc(method: str, seconds: float, bodies: list[str], info: dict) -> str:
    doc = {
        "format": _FORMAT,
        "version": _VERSION,
        "method": str(method),
        "seconds": seconds if math.isfinite(seconds) else None,
        "bodies": list(bodies),
        "info": to_plain(info, json_safe=True),
    }
    return json.dumps(doc, indent=2, allow_nan=False) + "\n"


def _replace_file(path: Path, write) -> None:
    """``write(tmp)`` then rename ``tmp`` to ``path``: a reader (or a crash) never sees half a file."""
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)


class ResultAppender:
    """Write a result folder while tracking runs: the same files as :func:`write_result`, appended row by row.

    Parameters
    ----------
    out_dir : destination folder (created; files of the same names are replaced).
    take : the take header: rate, start time (of frame 0), bodies, rig (its observations are not used).
    method : result method name.
    with_std : the CSV has the std columns.
    realtime : the tracks have a real-time output (``<body>.realtime.tum``).
    flush_s : at most this long between writes to disk (s): a crash loses at most this much.

    Notes
    -----
    Rows arrive through :meth:`append` in frame order and are formatted in blocks (:attr:`BLOCK_ROWS`).
    Every ``flush_s`` (and on :meth:`close`) the rest is formatted and written, the files flushed and
    ``take.yaml``/``result.json`` rewritten (atomically) with the frames so far, so a folder left by a
    killed process reads back with :func:`read_result` up to its last flush. (Formatting one row on its own
    costs ~110 µs, ~18 µs a row in a block of 32: the per-column numpy and join calls dominate small blocks.)
    """

    def __init__(
        self,
        out_dir: str | Path,
        take: Take,
        method: str,
        *,
        with_std: bool,
        realtime: bool = True,
        flush_s: float = 0.5,
    ) -> None:
        self.out = Path(out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        self.take = take
        self.method = method
        self.flush_s = float(flush_s)
        self.n_rows = {b.name: 0 for b in take.bodies}
        self._t_flush = time.monotonic()
        write_bodies(take.bodies, self.out / BODIES_FILE)
        if take.rig is not None:
            write_rig(take.rig, self.out / RIG_FILE)
        header = BodyTrack.empty("", np.zeros(0))
        header.std = np.zeros((0, 6)) if with_std else None
        self._files: dict[str, tuple] = {}
        for b in take.bodies:
            csv = open(self.out / f"{b.name}.csv", "w", encoding="ascii")
            csv.write(_csv_header(header))
            tum = open(self.out / f"{b.name}.tum", "w", encoding="ascii")
            tum.write(TUM_HEADER + "\n")
            rt = None
            if realtime:
                rt = open(self.out / f"{b.name}.realtime.tum", "w", encoding="ascii")
                rt.write(TUM_HEADER + "\n")
            self._files[b.name] = (csv, tum, rt)
        self._pending: dict[str, list[BodyTrack]] = {b.name: [] for b in take.bodies}
        self._n_pending = {b.name: 0 for b in take.bodies}
        self.flush({}, float("nan"))

    def append(self, name: str, rows: BodyTrack, first_frame: int) -> None:
        """Append the final rows ``rows`` of body ``name``, frames ``first_frame ...`` (must follow the last)."""
        if first_frame != self.n_rows[name]:
            raise ValueError(f"ResultAppender: {name}: rows from frame {first_frame}, expected {self.n_rows[name]}")
        _check_track(name, rows)
        pending = self._pending[name]
        pending.append(rows)  # formatted in blocks: at the next flush, or once BLOCK_ROWS are waiting
        self.n_rows[name] += rows.n_frames
        self._n_pending[name] += rows.n_frames
        if self._n_pending[name] >= self.BLOCK_ROWS:
            self._write_pending(name)

    #: rows of one body formatted together at most (32: ~18 µs a row, against ~17 in blocks of 150 and ~110
    #: alone; a block is ~0.6 ms of one thread, so no flush holds a live session's other thread for long)
    BLOCK_ROWS = 32

    def _write_pending(self, only: str | None = None) -> None:
        """Format and write the rows appended and not yet written (one block per body; ``only``: that body)."""
        for name, chunks in self._pending.items():
            if not chunks or (only is not None and name != only):
                continue
            rows = _concat_tracks(chunks)
            csv, tum, rt = self._files[name]
            csv.write(_csv_rows(rows, self.n_rows[name] - rows.n_frames))
            lagged, realtime = _tum_rows(rows)
            tum.write(lagged)
            if rt is not None and realtime is not None:
                rt.write(realtime)
            chunks.clear()
            self._n_pending[name] = 0

    def due(self) -> bool:
        """True when the last flush is ``flush_s`` or more ago."""
        return time.monotonic() - self._t_flush >= self.flush_s

    def flush(self, info: dict, seconds: float) -> None:
        """Push the rows to disk; rewrite ``take.yaml`` and ``result.json`` with ``info`` and the frame count."""
        self._write_pending()
        for files in self._files.values():
            for f in files:
                if f is not None:
                    f.flush()
        n = min(self.n_rows.values(), default=0)
        t = self.take
        head = Take(t.rate_hz, n, t.start_time, t.bodies, Observations.empty(), t.rig, {}, t.meta)
        _replace_file(self.out / TAKE_FILE, lambda p: write_take_yaml(head, p))
        doc = _result_doc(self.method, seconds, list(self.n_rows), info)
        _replace_file(self.out / RESULT_JSON, lambda p: p.write_text(doc, encoding="utf-8"))
        self._t_flush = time.monotonic()

    def close(self, info: dict, seconds: float) -> Path:
        """Final flush; closes the files. Returns the folder."""
        self.flush(info, seconds)
        for files in self._files.values():
            for f in files:
                if f is not None:
                    f.close()
        return self.out


# ----------------------------------------------------------------------------------------------
# reading
# ----------------------------------------------------------------------------------------------


def _read_json(path: Path) -> dict:
    display = path.name
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise TakeFormatError(path, None, "file not found", display=display) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise TakeFormatError(path, None, f"cannot read file ({exc})", display=display) from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise TakeFormatError(path, exc.lineno, f"invalid JSON: {exc.msg}", display=display) from None
    if not isinstance(doc, dict) or doc.get("format") != _FORMAT:
        raise TakeFormatError(
            path, 1, f'not a graphmocap result file (expected "format": "{_FORMAT}")', display=display
        )
    if not isinstance(doc.get("method"), str):
        raise TakeFormatError(path, None, "method must be a text", display=display)
    if not (doc.get("seconds") is None or isinstance(doc.get("seconds"), (int, float))):
        raise TakeFormatError(path, None, "seconds must be a number or null", display=display)
    if not isinstance(doc.get("bodies"), list) or not all(isinstance(b, str) for b in doc["bodies"]):
        raise TakeFormatError(path, None, "bodies must be a list of names", display=display)
    if not isinstance(doc.get("info", {}), dict):
        raise TakeFormatError(path, None, "info must be a mapping", display=display)
    doc.setdefault("info", {})
    return doc


def _read_track_csv(path: Path, name: str, display: str) -> BodyTrack:
    def fail(line: int | None, msg: str) -> TakeFormatError:
        return TakeFormatError(path, line, msg, display=display)

    try:
        text = path.read_text(encoding="ascii")
    except FileNotFoundError:
        raise fail(None, "file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise fail(None, f"cannot read file ({exc})") from None
    lines = text.rstrip().split("\n")
    if not lines or not lines[0].strip():
        raise fail(1, "empty file (expected a header line)")
    header = tuple(c.strip() for c in lines[0].rstrip("\r").split(","))
    plain = RESULT_COLUMNS + (FLAGGED_COLUMN,)
    with_std = RESULT_COLUMNS + STD_COLUMNS + (FLAGGED_COLUMN,)
    if header not in (plain, with_std):
        raise fail(1, f"bad header {','.join(header)!r}: expected {','.join(plain)} (optionally with std columns)")
    has_std = header == with_std
    ncols = len(header)
    rows = lines[1:]
    n = len(rows)
    time = np.empty(n)
    pose = np.empty((n, 7))
    status = np.empty(n, dtype="<U12")
    ints = np.empty((n, 3), np.int64)  # planes_used, planes_rejected, iterations
    residual = np.empty(n)
    std = np.empty((n, 6)) if has_std else None
    flagged: list[tuple[int, int, int]] = []

    def num(text: str, line: int, col: str, *, empty_ok: bool = True) -> float:
        text = text.strip()
        if not text:
            if empty_ok:
                return math.nan
            raise fail(line, f"{col} is empty")
        try:
            x = float(text)
        except ValueError:
            raise fail(line, f"{col} must be a number, got {text!r}") from None
        if not math.isfinite(x):
            raise fail(line, f"{col} must be finite (write unknown values as empty fields), got {text!r}")
        return x

    def integer(text: str, line: int, col: str) -> int:
        try:
            return int(text.strip())
        except ValueError:
            raise fail(line, f"{col} must be an integer, got {text.strip()!r}") from None

    for k, raw in enumerate(rows):
        line = k + 2
        fields = raw.rstrip("\r").split(",")
        if len(fields) != ncols:
            raise fail(line, f"expected {ncols} columns, got {len(fields)}")
        if integer(fields[0], line, "frame") != k:
            raise fail(line, f"frame must be {k} (every frame, in order), got {fields[0].strip()!r}")
        time[k] = num(fields[1], line, "time", empty_ok=False)
        for j in range(7):
            pose[k, j] = num(fields[2 + j], line, RESULT_COLUMNS[2 + j])
        st = fields[9].strip()
        if st not in STATUSES:
            raise fail(line, f"unknown status {st!r} (allowed: {', '.join(STATUSES)})")
        status[k] = st
        ints[k, 0] = integer(fields[10], line, "planes_used")
        ints[k, 1] = integer(fields[11], line, "planes_rejected")
        residual[k] = num(fields[12], line, "residual_rms_m")
        ints[k, 2] = integer(fields[13], line, "iterations")
        if std is not None:
            for j in range(6):
                std[k, j] = num(fields[14 + j], line, STD_COLUMNS[j])
        flag_text = fields[-1].strip()
        if flag_text:
            for item in flag_text.split(";"):
                parts = item.split(":")
                if len(parts) != 2:
                    raise fail(line, f"flagged entries must be camera:marker, got {item!r}")
                flagged.append(
                    (k, integer(parts[0], line, "flagged camera"), integer(parts[1], line, "flagged marker"))
                )
    return BodyTrack(
        body=name,
        time=time,
        position=pose[:, :3].copy(),
        quat=pose[:, 3:].copy(),
        status=status,
        planes_used=ints[:, 0].copy(),
        planes_rejected=ints[:, 1].copy(),
        residual_rms_m=residual,
        iterations=ints[:, 2].copy(),
        std=std,
        flagged=flagged,
    )


def _read_realtime(path: Path, track: BodyTrack, rate_hz: float) -> None:
    """Fill ``track.extra['realtime_position'/'realtime_quat']`` from a TUM file aligned to the frames."""
    times, poses, line_of = read_tum_rows(path, display=path.name)
    n = track.n_frames
    pos = np.full((n, 3), np.nan)
    quat = np.full((n, 4), np.nan)
    if times.size:
        if n == 0:
            raise TakeFormatError(path, line_of(0), "pose for a track without frames", display=path.name)
        # nearest frame time: compare the two neighbours of the insertion point in the sorted frame times
        ins = np.searchsorted(track.time, times)
        lo = np.clip(ins - 1, 0, n - 1)
        hi = np.clip(ins, 0, n - 1)
        j = np.where(np.abs(track.time[lo] - times) <= np.abs(track.time[hi] - times), lo, hi)
        bad = np.flatnonzero(np.abs(track.time[j] - times) > 0.25 / rate_hz)
        if bad.size:
            i = int(bad[0])
            raise TakeFormatError(
                path, line_of(i), f"time {float(times[i])!r} matches no frame time", display=path.name
            )
        dup = np.flatnonzero(np.diff(j) == 0)
        if dup.size:
            i = int(dup[0]) + 1
            raise TakeFormatError(path, line_of(i), f"second pose for frame {j[i]}", display=path.name)
        pos[j] = poses[:, :3]
        quat[j] = poses[:, 3:]
    track.extra["realtime_position"] = pos
    track.extra["realtime_quat"] = quat
