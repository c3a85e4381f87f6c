"""Export a result folder (written by :func:`graphmocap.io.results.write_result`) to C3D, TUM or one CSV.

* ``c3d`` — the reconstructed marker trajectories of every body: the world position ``R X + t`` of each
  marker at each frame, labels ``<body>:<markerID>``, ``POINT:RATE`` the take's rate, ``POINT:UNITS``
  ``mm`` (metres are converted at this boundary). Frames without a pose are *missing* the C3D way:
  coordinates 0 and residual −1 (readers such as ezc3d return NaN for them). Valid points get
  residual 0: C3D's residual field holds whole multiples of ``|POINT:SCALE|`` (1 mm here), too coarse for
  sub-millimetre plane residuals.
* ``tum`` — one ``time tx ty tz qx qy qz qw`` file per body (the frames with a pose), readable by evo.
* ``ndi3d`` — the marker trajectories as an NDI floating-point 3D file (items = markers in the order of
  ``c3d``, mm, missing values ``−3.697e28``; :mod:`graphmocap.io.ndi`), the comment naming the labels' bodies.
* ``ndi6d`` — one item per body, 7 subitems ``q0, qx, qy, qz, tx, ty, tz`` (scalar-first quaternion, mm),
  frames without a pose missing.
* ``csv`` — one table of every body's frames: a ``body`` column, then the columns of ``<body>.csv``
  (the ``std_*`` columns when any body has them, empty for a body without).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from graphmocap.core.geometry import quat_to_rotmat
from graphmocap.core.model import RigidBody
from graphmocap.core.result import BodyTrack, TrackResult
from graphmocap.io.errors import TakeFormatError
from graphmocap.io.results import RESULT_COLUMNS, RESULT_JSON, STD_COLUMNS, read_result
from graphmocap.io.tum import write_tum

__all__ = ["EXPORT_FORMATS", "export_result", "marker_trajectories", "write_c3d"]

#: Formats accepted by :func:`export_result`.
EXPORT_FORMATS = ("c3d", "tum", "csv", "ndi3d", "ndi6d")

_M_TO_MM = 1e3


def _load(result_dir: Path) -> tuple[TrackResult, tuple[RigidBody, ...], float, float]:
    """:func:`read_result` with errors that name the file by its full path."""
    if not result_dir.exists():
        raise FileNotFoundError(f"{result_dir}: no such result folder")
    if not result_dir.is_dir():
        raise NotADirectoryError(f"{result_dir}: not a folder (expected a result folder written by write_result)")
    if not (result_dir / RESULT_JSON).is_file():
        raise TakeFormatError(
            result_dir / RESULT_JSON,
            None,
            f"not a result folder: {RESULT_JSON} is missing (expected a folder written by graphmocap track)",
            display=str(result_dir / RESULT_JSON),
        )
    try:
        return read_result(result_dir)
    except TakeFormatError as e:
        # read_result names files relative to the folder; name them in full for the user
        raise TakeFormatError(e.path, e.line, e.message, display=str(e.path)) from None


def marker_trajectories(
    tracks: dict[str, BodyTrack], bodies: tuple[RigidBody, ...] | list[RigidBody]
) -> tuple[list[str], np.ndarray]:
    """World marker positions of every body at every frame.

    Parameters
    ----------
    tracks : body name → track (every frame of the take)
    bodies : the rigid bodies (marker IDs and body-frame points, m)

    Returns
    -------
    labels : ``<body>:<markerID>`` per point, bodies in ``tracks`` order, markers in ID order
    points : (F, P, 3) world positions ``R X + t`` (m), NaN in frames without a pose
    """
    by_name = {b.name: b for b in bodies}
    labels: list[str] = []
    columns: list[np.ndarray] = []
    n_frames = None
    for name, tr in tracks.items():
        if name not in by_name:
            raise ValueError(f"export: body {name!r} has a track but no marker description in bodies.yaml")
        if n_frames is not None and tr.n_frames != n_frames:
            raise ValueError(f"export: track {name!r} has {tr.n_frames} frames, the others {n_frames}")
        n_frames = tr.n_frames
        b = by_name[name]
        ok = tr.valid & np.all(np.isfinite(tr.position), axis=1) & np.all(np.isfinite(tr.quat), axis=1)
        R = np.full((tr.n_frames, 3, 3), np.nan)
        R[ok] = quat_to_rotmat(tr.quat[ok])
        order = np.argsort(b.marker_ids)
        p = np.einsum("fab,mb->fma", R, b.points[order]) + tr.position[:, None, :]  # p = R X + t
        p[~ok] = np.nan
        columns.append(p)
        labels += [f"{name}:{int(i)}" for i in b.marker_ids[order]]
    if not columns:
        return labels, np.zeros((0, 0, 3))
    return labels, np.concatenate(columns, axis=1)


def write_c3d(path: str | Path, labels: list[str], points_m: np.ndarray, rate_hz: float) -> Path:
    """Write marker trajectories to a C3D file (float format, millimetres).

    Parameters
    ----------
    path : file to write (a ``.c3d`` suffix is required by ezc3d)
    labels : (P,) point labels
    points_m : (F, P, 3) positions (m); rows with a NaN are written as missing (0, 0, 0, residual −1)
    rate_hz : POINT:RATE (Hz)

    Returns
    -------
    Path written.
    """
    import ezc3d  # local: only this format needs the binding

    path = Path(path)
    if path.suffix.lower() != ".c3d":
        raise ValueError(f"{path}: a C3D file name must end in .c3d")
    pts = np.asarray(points_m, float)
    n_frames, n_points = pts.shape[0], pts.shape[1]
    if len(labels) != n_points:
        raise ValueError(f"write_c3d: {len(labels)} labels for {n_points} points")
    missing = ~np.all(np.isfinite(pts), axis=2)  # (F, P)
    data = np.zeros((4, n_points, n_frames))
    data[:3] = np.where(missing[..., None], 0.0, pts * _M_TO_MM).transpose(2, 1, 0)  # (3, P, F), mm
    data[3] = 1.0  # homogeneous coordinate, as ezc3d expects
    residuals = np.where(missing, -1.0, 0.0).T[None]  # (1, P, F): −1 marks an invalid point (C3D convention)
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [float(rate_hz)]
    c["parameters"]["POINT"]["LABELS"]["value"] = tuple(labels)
    c["parameters"]["POINT"]["DESCRIPTIONS"]["value"] = tuple(lab.split(":", 1)[0] for lab in labels)
    c.add_parameter("POINT", "UNITS", "mm")
    c["data"]["points"] = data
    c["data"]["meta_points"] = {"residuals": residuals}
    path.parent.mkdir(parents=True, exist_ok=True)
    c.write(str(path))
    return path


def _csv_text(values: np.ndarray) -> list[str]:
    """repr-exact texts, NaN as the empty field (the convention of ``<body>.csv``)."""
    return ["" if x != x else repr(x) for x in np.asarray(values, float).tolist()]


def _write_merged_csv(path: Path, tracks: dict[str, BodyTrack]) -> Path:
    with_std = any(t.std is not None for t in tracks.values())
    header = ["body", *RESULT_COLUMNS, *(STD_COLUMNS if with_std else ()), "flagged"]
    blocks: list[str] = []
    for name, t in tracks.items():
        n = t.n_frames
        flagged: dict[int, list[str]] = {}
        for f, cam, marker in t.flagged:
            flagged.setdefault(int(f), []).append(f"{int(cam)}:{int(marker)}")
        cols: list[list[str]] = [[name] * n, list(map(str, range(n))), _csv_text(t.time)]
        cols += [_csv_text(t.position[:, j]) for j in range(3)]
        cols += [_csv_text(t.quat[:, j]) for j in range(4)]
        cols.append([str(s) for s in np.asarray(t.status).tolist()])
        cols.append(list(map(str, np.asarray(t.planes_used, np.int64).tolist())))
        cols.append(list(map(str, np.asarray(t.planes_rejected, np.int64).tolist())))
        cols.append(_csv_text(t.residual_rms_m))
        cols.append(list(map(str, np.asarray(t.iterations, np.int64).tolist())))
        if with_std:
            std = np.full((n, 6), np.nan) if t.std is None else np.asarray(t.std, float)
            cols += [_csv_text(std[:, j]) for j in range(6)]
        cols.append([";".join(flagged.get(k, ())) for k in range(n)])
        if n:
            blocks.append("\n".join(map(",".join, zip(*cols, strict=True))))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join([",".join(header), *blocks]) + "\n", encoding="utf-8")
    return path


def _write_tums(out: Path, tracks: dict[str, BodyTrack]) -> list[Path]:
    names = list(tracks)
    if out.suffix.lower() == ".tum":
        if len(names) != 1:
            raise ValueError(f"{out}: the result has {len(names)} bodies ({', '.join(names)}); give a folder for TUM")
        targets = {names[0]: out}
    else:
        if out.exists() and not out.is_dir():
            raise NotADirectoryError(f"{out}: exists and is not a folder (TUM export writes <body>.tum files into it)")
        targets = {n: out / f"{n}.tum" for n in names}
    written = []
    for n, p in targets.items():
        t = tracks[n]
        ok = t.valid & np.all(np.isfinite(t.position), axis=1) & np.all(np.isfinite(t.quat), axis=1)
        write_tum(p, t.time[ok], np.hstack([t.position, t.quat])[ok])
        written.append(p)
    return written


def _write_ndi(out: Path, fmt: str, tracks: dict[str, BodyTrack], bodies, rate_hz: float) -> Path:
    from graphmocap.io.ndi import make_ndi_3d, make_ndi_6d, write_ndi

    names = ",".join(tracks)
    if fmt == "ndi3d":
        labels, pts = marker_trajectories(tracks, bodies)
        return write_ndi(out, make_ndi_3d(pts, rate_hz, f"graphmocap 3D {names}"[:60]))
    poses = []
    for t in tracks.values():
        ok = t.valid & np.all(np.isfinite(t.position), axis=1) & np.all(np.isfinite(t.quat), axis=1)
        p = np.hstack([t.position, t.quat])
        p[~ok] = np.nan
        poses.append(p)
    arr = np.stack(poses, axis=1) if poses else np.zeros((0, 0, 7))  # (F, bodies, 7)
    return write_ndi(out, make_ndi_6d(arr, rate_hz, f"graphmocap 6D {names}"[:60]))


def export_result(result_dir: str | Path, fmt: str, out: str | Path) -> list[Path]:
    """Convert a result folder to another format.

    Parameters
    ----------
    result_dir : folder written by :func:`graphmocap.io.results.write_result` (``<body>.csv``, ``<body>.tum``,
        ``bodies.yaml``, ``take.yaml``, ``result.json``)
    fmt : ``c3d`` (``out`` a ``.c3d`` file), ``tum`` (``out`` a folder, or a ``.tum`` file when the result has
        one body), ``csv``, ``ndi3d`` or ``ndi6d`` (``out`` a file)
    out : destination; parent folders are created, existing files replaced

    Returns
    -------
    The files written.

    Raises
    ------
    FileNotFoundError, NotADirectoryError
        ``result_dir`` does not exist or is not a folder.
    TakeFormatError
        ``result_dir`` is not a result folder or one of its files is malformed (the message names the file).
    ValueError
        Unknown ``fmt`` or an unsuitable ``out``.
    """
    fmt = str(fmt).lower()
    if fmt not in EXPORT_FORMATS:
        raise ValueError(f"export: unknown format {fmt!r}; choose one of {', '.join(EXPORT_FORMATS)}")
    result, bodies, rate_hz, _start = _load(Path(result_dir))
    out = Path(out)
    if fmt == "c3d":
        labels, pts = marker_trajectories(result.tracks, bodies)
        return [write_c3d(out, labels, pts, rate_hz)]
    if fmt == "tum":
        return _write_tums(out, result.tracks)
    if fmt in ("ndi3d", "ndi6d"):
        return [_write_ndi(out, fmt, result.tracks, bodies, rate_hz)]
    return [_write_merged_csv(out, result.tracks)]
