"""TUM trajectory files: ``time tx ty tz qx qy qz qw`` per line.

The pose maps body to world, ``x_world = R(q) x_body + t``, lengths in metres, the quaternion stored
``[qx, qy, qz, qw]``. Lines are space separated; ``#`` starts a comment (whole-line or trailing); blank
lines are ignored. This is the format evo (``evo_ape tum ...``) reads.

Writing uses ``%.9f`` for the time (nanoseconds, what evo and the TUM tools expect) and Python's
shortest round-trip ``repr`` for the seven pose values, so a write/read round trip gives the pose values
back bit-identically.
"""

from __future__ import annotations

import io
import re
import warnings
from pathlib import Path

import numpy as np

from graphmocap.io.errors import TakeFormatError

__all__ = ["read_tum", "write_tum", "tum_lines", "TUM_HEADER"]

#: Comment line written at the top of every TUM file.
TUM_HEADER = "# timestamp tx ty tz qx qy qz qw"

# Accepted spelling of one number (a strict subset of what Python's float() takes: no underscores,
# no hex). Shared with the CSV readers of graphmocap.io.take_io.
FLOAT_RE = re.compile(
    rb"[ \t]*[+-]?(?:(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?|nan|inf|infinity)[ \t]*\Z", re.IGNORECASE
)

#: Largest accepted deviation of a quaternion's norm from 1.
QUAT_NORM_TOL = 1e-3


def read_tum(path: str | Path, *, display: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM trajectory file.

    Parameters
    ----------
    path : file to read.
    display : how to name the file in error messages (default: ``path`` as given).

    Returns
    -------
    times : (N,) float64 seconds, strictly increasing
    poses : (N, 7) float64 ``[tx, ty, tz, qx, qy, qz, qw]`` (body → world, metres)

    Raises
    ------
    TakeFormatError
        Missing/unreadable file, a line without exactly 8 numbers, a non-number, a non-finite value,
        time not increasing, or a quaternion whose norm is not 1 within :data:`QUAT_NORM_TOL`.
    """
    times, poses, _ = read_tum_rows(path, display=display)
    return times, poses


def read_tum_rows(path: str | Path, *, display: str | None = None) -> tuple[np.ndarray, np.ndarray, object]:
    """Like :func:`read_tum`, plus a function mapping a data-row index to its 1-based line number.

    The extra return value lets callers (the take reader aligning truth to frames) report their own
    errors at the right line.
    """
    path = Path(path)
    name = str(path) if display is None else display
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise TakeFormatError(path, None, "file not found", display=name) from None
    except OSError as exc:
        raise TakeFormatError(path, None, f"cannot read file ({exc.strerror or exc})", display=name) from None

    arr = _fast_parse(data)
    if arr is None:
        arr = _slow_parse(data, path, name)
    times, poses = arr[:, 0].copy(), arr[:, 1:].copy()

    def line_of(row: int) -> int:
        return _data_line_numbers(data)[row]

    # validation, vectorised: report the earliest offending data row
    bad: list[tuple[int, str]] = []
    nonfinite = np.flatnonzero(~np.all(np.isfinite(arr), axis=1))
    if nonfinite.size:
        bad.append((int(nonfinite[0]), "non-finite value"))
    back = np.flatnonzero(np.diff(times) <= 0)
    if back.size:
        i = int(back[0]) + 1
        bad.append((i, f"time {float(times[i])!r} does not increase (previous {float(times[i - 1])!r})"))
    qn = np.linalg.norm(poses[:, 3:7], axis=1)
    off = np.flatnonzero(np.abs(qn - 1.0) > QUAT_NORM_TOL)  # NaN norms are caught as non-finite above
    if off.size:
        i = int(off[0])
        bad.append((i, f"quaternion norm {qn[i]:.6g} is not 1"))
    if bad:
        row, msg = min(bad, key=lambda b: b[0])
        raise TakeFormatError(path, line_of(row), msg, display=name)
    return times, poses, line_of


def write_tum(path: str | Path, times: np.ndarray, poses: np.ndarray, *, header: bool = True) -> None:
    """Write a TUM trajectory file (parent folders are created).

    Parameters
    ----------
    path : file to write (overwritten).
    times : (N,) seconds, written ``%.9f``.
    poses : (N, 7) ``[tx, ty, tz, qx, qy, qz, qw]`` (body → world, metres), written repr-exact.
    header : write the :data:`TUM_HEADER` comment line first.

    Raises
    ------
    ValueError
        Shapes do not match or a value is not finite (filter failed frames out before writing).
    """
    body = tum_lines(times, poses)
    text = (TUM_HEADER + "\n" if header else "") + body
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="ascii")


def tum_lines(times: np.ndarray, poses: np.ndarray) -> str:
    """The TUM lines of :func:`write_tum` (each ending in a newline; no header)."""
    times = np.asarray(times, dtype=float).reshape(-1)
    poses = np.asarray(poses, dtype=float)
    if poses.ndim != 2 or poses.shape != (times.shape[0], 7):
        raise ValueError(f"write_tum: need times (N,) and poses (N, 7), got {times.shape} and {poses.shape}")
    if not (np.all(np.isfinite(times)) and np.all(np.isfinite(poses))):
        raise ValueError("write_tum: non-finite time or pose value (drop those rows before writing)")
    cols = [list(map("%.9f".__mod__, times.tolist()))]
    cols += [list(map(repr, poses[:, j].tolist())) for j in range(7)]
    return "".join(line + "\n" for line in map(" ".join, zip(*cols, strict=True)))


def _fast_parse(data: bytes) -> np.ndarray | None:
    """(N, 8) array via numpy's C parser, or None when anything is unusual (then the slow path decides)."""
    if not data.strip():
        return np.zeros((0, 8))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            arr = np.loadtxt(io.BytesIO(data), dtype=np.float64, comments="#", ndmin=2)
    except Exception:  # any parse problem: let the line-by-line pass name the line
        return None
    if arr.ndim != 2 or arr.shape[1] != 8:
        return None
    return arr


def _slow_parse(data: bytes, path: Path, name: str) -> np.ndarray:
    """Line-by-line parse that names the first bad line."""
    rows: list[list[float]] = []
    for lineno, raw in enumerate(data.split(b"\n"), start=1):
        text = raw.split(b"#", 1)[0].strip()
        if not text:
            continue
        fields = text.split()
        if len(fields) != 8:
            raise TakeFormatError(
                path,
                lineno,
                f"expected 8 space-separated values (time tx ty tz qx qy qz qw), got {len(fields)}",
                display=name,
            )
        row = []
        for f in fields:
            if not FLOAT_RE.match(f):
                raise TakeFormatError(path, lineno, f"not a number: {_show(f)}", display=name)
            row.append(float(f))
        rows.append(row)
    return np.array(rows, dtype=float).reshape(-1, 8)


def _data_line_numbers(data: bytes) -> list[int]:
    """1-based line numbers of the data (non-blank, non-comment) lines."""
    return [i for i, raw in enumerate(data.split(b"\n"), start=1) if raw.split(b"#", 1)[0].strip()]


def _show(token: bytes, limit: int = 40) -> str:
    s = token.decode("utf-8", errors="replace").strip()
    return repr(s if len(s) <= limit else s[:limit] + "...")
