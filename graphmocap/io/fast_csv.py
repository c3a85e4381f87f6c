"""Fast, exact CSV parsing of numeric tables (the observations of a take), with line-numbered errors.

The rows are parsed in one pass over the bytes: with numba by a compiled tokenizer whose decimal →
double conversion is exact (Clinger's fast path, else double-double arithmetic with a
rounding-boundary check that hands the rare undecided token to Python's ``float``); without numba
(or for small files, where the JIT warm-up would dominate) by ``numpy.loadtxt``'s C parser. Anything
unusual (spaces, a bad line) falls back to a line-by-line pass from the first row the fast parser
rejected, which names the line. All three engines give bit-identical results.

The numba kernel stays one function (splitting the tokenizer loop would cost speed), which is why
this module is longer than the others.
"""

from __future__ import annotations

import io
import re
import warnings
from collections.abc import Collection
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from graphmocap.io.errors import TakeFormatError
from graphmocap.io.tum import FLOAT_RE

__all__ = ["CsvParser", "CsvTable", "read_csv_file"]

_NUMBA_MIN_BYTES = 1 << 20  # smaller CSV bodies go to numpy's parser (no JIT warm-up)
_INT_RE = re.compile(rb"[ \t]*[+-]?[0-9]+[ \t]*\Z")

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
        import numba  # a dependency, but the numpy engine covers an environment without it

        _KERNEL = numba.njit(cache=True, nogil=True)(_csv_kernel)
    return _KERNEL


def _numba_available() -> bool:
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


@dataclass
class CsvTable:
    """Parsed CSV rows: integer columns, float columns, and the first syntax error (rows before it)."""

    ints: np.ndarray
    floats: np.ndarray
    error: TakeFormatError | None


class CsvParser:
    """One CSV file under parsing: its columns (``int_columns`` are integers, the rest floats), where its rows start."""

    def __init__(
        self,
        path: Path,
        display: str,
        columns: tuple[str, ...],
        int_columns: Collection[str] = (),
        first_line: int = 2,
    ) -> None:
        self.path = path
        self.display = display
        self.columns = columns
        self.kinds = tuple(0 if c in int_columns else 1 for c in columns)
        self.first_line = first_line
        self.n_int = sum(1 for k in self.kinds if k == 0)
        self.n_float = len(self.kinds) - self.n_int

    def error(self, line: int | None, message: str) -> TakeFormatError:
        return TakeFormatError(self.path, line, message, display=self.display)

    def parse(self, data: bytes, start: int, end: int, engine: str = "auto") -> CsvTable:
        """Parse the rows in ``data[start:end]`` (the file without its header line and trailing blanks)."""
        if end <= start:
            return CsvTable(np.zeros((0, self.n_int), np.int64), np.zeros((0, self.n_float)), None)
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

    def _parse_numba(self, data: bytes, start: int, end: int) -> CsvTable:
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
            return CsvTable(ints, floats, None)
        rest = self._parse_python(data[start + int(offset) : end], good)
        return CsvTable(
            np.concatenate([ints[:good], rest.ints]), np.concatenate([floats[:good], rest.floats]), rest.error
        )

    def _parse_numpy(self, body: bytes) -> CsvTable | None:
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
        return CsvTable(ints, floats, None)

    def _parse_python(self, chunk: bytes, first_row: int) -> CsvTable:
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
        return CsvTable(ints, floats, error)


def _token(f: bytes, limit: int = 40) -> str:
    s = f.decode("utf-8", errors="replace").strip()
    return repr(s if len(s) <= limit else s[:limit] + "...")


def read_csv_file(path: Path, display: str) -> tuple[tuple[str, ...], bytes, int, int]:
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
