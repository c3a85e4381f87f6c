"""NDI floating-point files (Optotrak / First Principles / NDI Toolbench): read and write, bit for bit.

Layout (all little-endian; the header is 256 bytes)
---------------------------------------------------

======  ====  ========  ===============================================================
offset  size  type      field
======  ====  ========  ===============================================================
0       1     uint8     file type, ``0x20`` (32) for the floating-point format
1       2     int16     items (markers in raw and 3D files, rigid bodies in 6D files)
3       2     int16     subitems (sensors in a raw file, 3 in a 3D file, 6D: see below)
5       4     int32     frames
9       4     float32   collection frequency (Hz)
13      60    char      user comment (NUL padded)
73      60    char      system comment (e.g. ``OPTOTRAK Data File``)
133     30    char      file description
163     2     int16     cut-off filter frequency (Hz, 0: none)
165     8     char      time of collection (``HH:MM:SS``)
173     2     —         unused
175     8     char      date of collection (``MM/DD/YY``)
183     73    bytes     extended header (kept verbatim; files from NDI software carry the
                        key 12345 as int16 at offset 189)
======  ====  ========  ===============================================================

Then ``frames × items × subitems`` ``float32`` values, frame-major (all subitems of item 0, then item 1,
...). A *missing* value is a large negative number: NDI writes ``−3.697314e28`` (bytes ``ee ee ee ee``),
and any value below :data:`MISSING_THRESHOLD` (−1e28) reads as missing.

Kinds of file (by content, the format is the same):

* raw (``R#nnn.Snn``): one reading per (marker, sensor), subitem ``s`` the sensor — a position sensor
  of an Optotrak 3020 is three linear CCDs, so a raw file of one position sensor has 3 subitems;
* 3D (``.n3d``, ``C#nnn.nnn``): subitems 3, marker positions ``x, y, z`` in millimetres;
* 6D: one item per rigid body. The layout of its subitems is not fixed by the floating-point format
  itself; this module writes and reads 7 subitems ``q0, qx, qy, qz, tx, ty, tz`` (scalar-first unit
  quaternion of body → world, translation in mm), and also reads 8 (the same plus an RMS error, mm).

:func:`read_ndi` / :func:`write_ndi` keep every header byte and every value bit (the missing value too),
so a read/write round trip reproduces the file exactly. Errors are
:class:`~graphmocap.io.errors.TakeFormatError` reading ``<file>: header: …`` or ``<file>: frame K: …``
(K 0-based; the CLI turns them into exit code 2).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from graphmocap.io.errors import TakeFormatError

__all__ = [
    "NDI_FILE_TYPE",
    "NDI_HEADER_BYTES",
    "MISSING_VALUE",
    "MISSING_THRESHOLD",
    "NdiFile",
    "read_ndi",
    "write_ndi",
    "ndi_missing",
    "ndi_3d_positions_m",
    "ndi_6d_poses",
    "make_ndi_3d",
    "make_ndi_6d",
]

NDI_FILE_TYPE = 0x20
NDI_HEADER_BYTES = 256
#: The value NDI software writes for a missing reading (float32 bytes ``ee ee ee ee``).
MISSING_VALUE = np.frombuffer(b"\xee\xee\xee\xee", "<f4")[0]
#: Values below this are missing (NDI: "any value less than −1e28").
MISSING_THRESHOLD = -1e28

# offset, struct format; the header's fixed part (the extended header follows at 183)
_HEAD = struct.Struct("<BhhIf60s60s30sh8s2s8s73s")
assert _HEAD.size == NDI_HEADER_BYTES
_MM_TO_M = 1e-3


@dataclass
class NdiFile:
    """The contents of an NDI floating-point file.

    Attributes
    ----------
    data : (frames, items, subitems) float32 array, values as stored (missing ones below −1e28)
    frequency_hz : float, the collection frequency (a float32 in the file)
    user_comment, system_comment, description : bytes, NUL padded to 60, 60 and 30 bytes on writing
    cutoff_hz : int, cut-off filter frequency (int16)
    time, date : bytes of 8 (``HH:MM:SS``, ``MM/DD/YY``)
    unused : the 2 bytes at offset 173
    extended : the 73-byte extended header, verbatim
    file_type : int, the first byte (``0x20``)
    """

    data: np.ndarray
    frequency_hz: float
    user_comment: bytes = b""
    system_comment: bytes = b"OPTOTRAK Data File"
    description: bytes = b""
    cutoff_hz: int = 0
    time: bytes = b""
    date: bytes = b""
    unused: bytes = b"\x00\x00"
    extended: bytes = field(default=b"\x00" * 6 + struct.pack("<h", 12345) + b"\x00" * 65)
    file_type: int = NDI_FILE_TYPE

    @property
    def n_frames(self) -> int:
        return int(self.data.shape[0])

    @property
    def n_items(self) -> int:
        return int(self.data.shape[1])

    @property
    def n_subitems(self) -> int:
        return int(self.data.shape[2])

    def comment(self) -> str:
        """The user comment as text (up to the first NUL)."""
        return self.user_comment.split(b"\x00", 1)[0].decode("latin-1")


def ndi_missing(values: np.ndarray) -> np.ndarray:
    """Boolean mask of missing values (below :data:`MISSING_THRESHOLD`, or not finite)."""
    v = np.asarray(values)
    return ~np.isfinite(v) | (v < MISSING_THRESHOLD)


def _fail(path: Path, where: str, message: str) -> TakeFormatError:
    # no line numbers in a binary file: "file: header: ..." or "file: frame K: ..."
    return TakeFormatError(path, None, f"{where}: {message}")


def read_ndi(path: str | Path) -> NdiFile:
    """Read an NDI floating-point file (see the module docstring for the layout).

    Returns
    -------
    NdiFile with ``data`` of shape (frames, items, subitems), float32, as stored.

    Raises
    ------
    TakeFormatError
        ``<file>: header: …`` for a short header, a wrong file type, negative counts or a bad frequency;
        ``<file>: frame K: …`` when the file ends inside frame K (truncated) or carries extra bytes after
        the last frame.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise TakeFormatError(path, None, "no such NDI file") from None
    if len(raw) < NDI_HEADER_BYTES:
        raise _fail(path, "header", f"file has {len(raw)} bytes, an NDI header needs {NDI_HEADER_BYTES}")
    (ftype, items, subitems, frames, freq, user, system, descr, cutoff, tm, unused, date, ext) = _HEAD.unpack_from(raw)
    if ftype != NDI_FILE_TYPE:
        raise _fail(path, "header", f"file type byte is 0x{ftype:02x}, expected 0x20 (NDI floating-point format)")
    if items < 0 or subitems < 0:
        raise _fail(path, "header", f"negative item count (items {items}, subitems {subitems})")
    if frames > 2**31 - 1:
        raise _fail(path, "header", f"frame count {frames} is negative as an int32")
    if not (np.isfinite(freq) and freq > 0):
        raise _fail(path, "header", f"frequency {freq!r} Hz is not positive")
    per_frame = items * subitems * 4
    body = len(raw) - NDI_HEADER_BYTES
    if per_frame == 0:
        if body:
            raise _fail(path, "frame 0", f"{body} bytes after the header, but items × subitems is 0")
        data = np.zeros((frames, items, subitems), np.float32)
    else:
        have = body // per_frame
        if have < frames or body % per_frame:
            k = min(have, frames)
            if k < frames:
                got = body - k * per_frame
                raise _fail(
                    path,
                    f"frame {k}",
                    f"file ends after {got} of the frame's {per_frame} bytes "
                    f"(header says {frames} frames of {items} items × {subitems} subitems; truncated)",
                )
        if body != frames * per_frame:
            raise _fail(
                path,
                f"frame {frames}",
                f"{body - frames * per_frame} bytes after the last frame (header says {frames} frames)",
            )
        data = np.frombuffer(raw, "<f4", count=frames * items * subitems, offset=NDI_HEADER_BYTES)
        data = data.reshape(frames, items, subitems).astype(np.float32)  # native copy
    return NdiFile(
        data=data,
        frequency_hz=float(freq),
        user_comment=user,
        system_comment=system,
        description=descr,
        cutoff_hz=int(cutoff),
        time=tm,
        date=date,
        unused=unused,
        extended=ext,
        file_type=int(ftype),
    )


def _pad(b: bytes | str, n: int, what: str) -> bytes:
    if isinstance(b, str):
        b = b.encode("latin-1")
    if len(b) > n:
        raise ValueError(f"NDI {what} has {len(b)} bytes, at most {n} fit")
    return b + b"\x00" * (n - len(b))


def write_ndi(path: str | Path, f: NdiFile) -> Path:
    """Write ``f`` as an NDI floating-point file (exactly the bytes :func:`read_ndi` read).

    Raises
    ------
    ValueError
        ``data`` not 3-D, counts beyond int16/int32, text fields too long.
    """
    path = Path(path)
    data = np.asarray(f.data)
    if data.ndim != 3:
        raise ValueError(f"NDI data must be (frames, items, subitems), got shape {data.shape}")
    frames, items, subitems = data.shape
    if items > 32767 or subitems > 32767 or frames > 2**31 - 1:
        raise ValueError(f"NDI counts out of range (items {items}, subitems {subitems}, frames {frames})")
    head = _HEAD.pack(
        int(f.file_type),
        items,
        subitems,
        frames,
        float(f.frequency_hz),
        _pad(f.user_comment, 60, "user comment"),
        _pad(f.system_comment, 60, "system comment"),
        _pad(f.description, 30, "description"),
        int(f.cutoff_hz),
        _pad(f.time, 8, "time"),
        _pad(f.unused, 2, "unused field"),
        _pad(f.date, 8, "date"),
        _pad(f.extended, 73, "extended header"),
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as fh:
        fh.write(head)
        fh.write(np.ascontiguousarray(data, dtype="<f4").tobytes())
    return path


def ndi_3d_positions_m(f: NdiFile) -> np.ndarray:
    """(frames, items, 3) marker positions in metres from a 3D file (mm), NaN where missing.

    Raises
    ------
    ValueError
        The file does not have 3 subitems.
    """
    if f.n_subitems != 3:
        raise ValueError(f"an NDI 3D file has 3 subitems (x, y, z), this one has {f.n_subitems}")
    v = f.data.astype(float)
    miss = np.any(ndi_missing(f.data), axis=2)
    v = v * _MM_TO_M  # mm → m at the I/O boundary
    v[miss] = np.nan
    return v


def ndi_6d_poses(f: NdiFile) -> np.ndarray:
    """(frames, items, 7) poses ``[tx, ty, tz (m), qx, qy, qz, qw]`` from a 6D file, NaN rows where missing."""
    if f.n_subitems not in (7, 8):
        raise ValueError(f"an NDI 6D file here has 7 or 8 subitems (q0 qx qy qz tx ty tz [err]), got {f.n_subitems}")
    v = f.data[:, :, :7].astype(float)
    miss = np.any(ndi_missing(f.data[:, :, :7]), axis=2)
    out = np.empty(v.shape)
    out[..., :3] = v[..., 4:7] * _MM_TO_M
    out[..., 3:6] = v[..., 1:4]
    out[..., 6] = v[..., 0]
    out[miss] = np.nan
    return out


def _to_f32(values: np.ndarray) -> np.ndarray:
    """float32 with NaN → :data:`MISSING_VALUE`."""
    v = np.asarray(values, float)
    out = v.astype(np.float32)
    out[~np.isfinite(v)] = MISSING_VALUE
    return out


def make_ndi_3d(points_m: np.ndarray, frequency_hz: float, comment: str = "") -> NdiFile:
    """An NDI 3D file of (frames, markers, 3) positions in metres (NaN: missing), stored in mm."""
    p = np.asarray(points_m, float)
    if p.ndim != 3 or p.shape[2] != 3:
        raise ValueError(f"points must be (frames, markers, 3), got {p.shape}")
    miss = ~np.all(np.isfinite(p), axis=2)
    mm = p * 1e3  # m → mm
    mm[miss] = np.nan
    return NdiFile(_to_f32(mm), float(frequency_hz), user_comment=comment.encode("latin-1"))


def make_ndi_6d(poses: np.ndarray, frequency_hz: float, comment: str = "") -> NdiFile:
    """An NDI 6D file of (frames, bodies, 7) poses ``[tx, ty, tz (m), qx, qy, qz, qw]`` (NaN rows: missing).

    Stored as 7 subitems ``q0, qx, qy, qz, tx, ty, tz`` (scalar-first quaternion, mm).
    """
    p = np.asarray(poses, float)
    if p.ndim != 3 or p.shape[2] != 7:
        raise ValueError(f"poses must be (frames, bodies, 7), got {p.shape}")
    out = np.empty(p.shape)
    out[..., 0] = p[..., 6]
    out[..., 1:4] = p[..., 3:6]
    out[..., 4:7] = p[..., 0:3] * 1e3  # m → mm
    out[~np.all(np.isfinite(p), axis=2)] = np.nan
    return NdiFile(_to_f32(out), float(frequency_hz), user_comment=comment.encode("latin-1"))
