"""Calibration jobs behind ``graphmocap calibrate``: paired calibration from files, self-calibration of a take.

Paired (``--readings RAW --points POINTS``, both repeatable, paired in order): ``RAW`` is an NDI raw file
(item ``i`` = marker ``i + 1``, subitem ``s`` = sensor ``s``) or a readings take (its cameras are the sensors,
its bodies' markers the markers); ``POINTS`` an NDI 3D file (item ``i`` = marker ``i + 1``, mm) or a C3D
file (a label's trailing number is the marker ID, e.g. ``M003`` or ``wand:3``). Frames pair by index; the
two files of a trial must have the same frame count. The result is a rig of ``projective`` cameras.
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from graphmocap.calib.paired import PairedCalibration, PairedTrial, calibrate_paired
from graphmocap.core.model import Rig
from graphmocap.io.errors import TakeFormatError
from graphmocap.io.ndi import ndi_3d_positions_m, ndi_missing, read_ndi
from graphmocap.io.schema import write_rig

__all__ = ["load_paired_readings", "load_paired_points", "calibrate_paired_files"]

_TRAILING_INT = re.compile(r"(\d+)\s*$")


def load_paired_readings(path: str | Path) -> tuple[np.ndarray, list[int], list[int]]:
    """Readings of an NDI raw file or a readings take: ``(R (F, M, S) NaN where none, sensor IDs, marker IDs)``."""
    path = Path(path)
    if path.is_dir():
        from graphmocap.io.take_io import read_take_with_readings

        take, u = read_take_with_readings(path)
        if u is None:
            raise TakeFormatError(path / "observations.csv", 1, "paired calibration needs raw readings (column u)")
        obs = take.observations
        sensors = sorted(int(c) for c in (take.rig.ids if take.rig is not None else np.unique(obs.camera)))
        markers = sorted(int(m) for b in take.bodies for m in b.marker_ids)
        R = np.full((take.n_frames, len(markers), len(sensors)), np.nan)
        mi = np.searchsorted(markers, obs.marker)
        si = np.searchsorted(sensors, obs.camera)
        R[obs.frame, mi, si] = u
        return R, sensors, markers
    f = read_ndi(path)
    R = f.data.astype(float)
    R[ndi_missing(f.data)] = np.nan
    return R, list(range(f.n_subitems)), list(range(1, f.n_items + 1))


def load_paired_points(path: str | Path, markers: Sequence[int]) -> np.ndarray:
    """(F, M, 3) reference points (m, NaN where missing) of ``markers`` from an NDI 3D file or a C3D file."""
    path = Path(path)
    if path.suffix.lower() == ".c3d":
        from graphmocap.io.c3d_motion import read_c3d_points

        d = read_c3d_points(path)
        ids = []
        for lab in d.labels:
            m = _TRAILING_INT.search(lab)
            ids.append(int(m.group(1)) if m else None)
        out = np.full((d.points.shape[0], len(markers), 3), np.nan)
        for j, mid in enumerate(markers):
            if mid in ids:
                out[:, j] = d.points[:, ids.index(mid)]
        return out
    f = read_ndi(path)
    P = ndi_3d_positions_m(f)
    out = np.full((f.n_frames, len(markers), 3), np.nan)
    for j, mid in enumerate(markers):
        if 1 <= mid <= f.n_items:
            out[:, j] = P[:, mid - 1]
    return out


def calibrate_paired_files(
    readings: Sequence[str | Path],
    points: Sequence[str | Path],
    out: str | Path,
    *,
    distortion: Sequence[str] = (),
    report: str | Path | None = None,
) -> PairedCalibration:
    """Paired calibration from files (see the module docstring); writes the rig to ``out`` (and the JSON report).

    Raises
    ------
    ValueError
        Unequal numbers of ``readings`` and ``points``, trials with different sensors, frame counts that
        differ within a trial, or no sensor that could be calibrated.
    TakeFormatError
        A malformed input file.
    """
    if len(readings) != len(points) or not readings:
        raise ValueError(f"calibrate: {len(readings)} --readings but {len(points)} --points (they pair in order)")
    trials = []
    sensors0 = None
    for r_path, p_path in zip(readings, points, strict=True):
        R, sensors, markers = load_paired_readings(r_path)
        if sensors0 is None:
            sensors0 = sensors
        elif sensors != sensors0:
            raise ValueError(f"calibrate: {r_path} has sensors {sensors}, the first trial {sensors0}")
        P = load_paired_points(p_path, markers)
        if P.shape[0] != R.shape[0]:
            raise ValueError(f"calibrate: {r_path} has {R.shape[0]} frames but {p_path} has {P.shape[0]}")
        trials.append(PairedTrial(R, P, str(r_path)))
    cal = calibrate_paired(trials, sensors0, distortion=distortion)
    if not cal.fits:
        raise ValueError("calibrate: no sensor could be calibrated: " + "; ".join(cal.failed.values()))
    write_rig(Rig(tuple(f.camera for f in cal.fits.values())), out)
    if report is not None:
        Path(report).write_text(json.dumps(cal.to_json(), indent=1, allow_nan=True), encoding="utf-8")
    return cal


def initial_poses(take, body_name: str, settings: dict | None = None) -> np.ndarray:
    """(n_frames, 7) per-frame poses ``[t, q]`` of ``body_name`` from the baseline tracker (NaN where it failed)."""
    from graphmocap.tools.track import run_method

    res = run_method(take.with_bodies([body_name]), "baseline", settings)
    tr = res.tracks[body_name]
    poses = np.hstack([tr.position, tr.quat])
    poses[~tr.valid] = np.nan
    return poses


def take_with_rig(take, rig: Rig, nominal: dict | None = None):
    """``take`` with its planes re-derived from its raw readings through ``rig`` (the rig replaced)."""
    from dataclasses import replace

    from graphmocap.core.readings import planes_from_readings

    obs = take.observations
    if obs.reading is None:
        raise ValueError("self-calibration needs a take of raw readings (observations.csv with column u)")
    n, d, s = planes_from_readings(rig, obs.camera, obs.reading, nominal)
    obs2 = replace(obs, normal=n, offset=d, sigma=s)
    return replace(take, observations=obs2, rig=rig)


def self_calibrate_files(
    take_dir: str | Path,
    rig_path: str | Path,
    out: str | Path,
    *,
    refine: Sequence[str] = ("pose", "intrinsics"),
    fix: Sequence[int] = (),
    body: str | None = None,
    frame_step: int = 1,
    **options,
):
    """Self-calibrate the rig ``rig_path`` over the readings take ``take_dir``; writes the calibrated rig to ``out``.

    The body's initial poses come from the baseline tracker with the initial rig; then
    :func:`graphmocap.calib.bundle.self_calibrate` (``options`` are passed on).

    Returns
    -------
    graphmocap.calib.bundle.BundleResult
    """
    from graphmocap.calib.bundle import self_calibrate
    from graphmocap.io.schema import read_rig
    from graphmocap.io.take_io import read_take

    take = read_take(take_dir)
    rig, nominal = read_rig(rig_path, display=str(rig_path))
    missing = sorted(set(np.unique(take.observations.camera).tolist()) - set(rig.ids.tolist()))
    if missing:
        raise ValueError(f"calibrate: {rig_path} lacks camera(s) {missing} of the take")
    if is_lighthouse_rig(rig):  # Lighthouse: one pose per station, the factory terms held fixed
        from dataclasses import replace

        bad = sorted(set(refine) - {"pose"})
        if bad:
            raise ValueError(
                f"calibrate: a Lighthouse rig refines only the station poses (--refine pose); not {', '.join(bad)}"
                " (the factory terms stay fixed)"
            )
        if take.observations.reading is None:
            raise ValueError(f"calibrate: {take_dir} has no raw angles (observations.csv column u)")
        lh, _ = refine_stations_take(replace(take, rig=rig), body=body, fix_cameras=fix, **options)
        write_rig(lh.rig, out, nominal)
        return lh
    take = take_with_rig(take, rig, nominal)
    name = body or take.bodies[0].name
    b = take.body(name)
    poses = initial_poses(take, name)
    res = self_calibrate(take, rig, b, poses, refine=refine, fix=fix, frame_step=frame_step, **options)
    write_rig(res.rig, out, nominal)
    return res


def reevaluate_planes(take, result):
    """``take`` with the planes of distorting cameras re-evaluated at the markers' tracked positions.

    A projective camera with distortion (:mod:`graphmocap.core.projective`) turns a reading into a plane that
    depends on where along the focal line the marker is; tracking starts from planes evaluated at ``v = 0``.
    This re-derives each such plane at ``R X + t`` of ``result``'s pose of the marker's body in that frame
    (rows without a pose keep their plane), so a second tracking pass uses planes at the current estimate.
    """
    from dataclasses import replace

    from graphmocap.core.geometry import quat_to_rotmat

    obs = take.observations
    if obs.reading is None or take.rig is None:
        return take
    normal, offset = obs.normal.copy(), obs.offset.copy()
    for b in take.bodies:
        tr = result.tracks.get(b.name)
        if tr is None:
            continue
        idx = b.index_of(obs.marker)
        for cam in take.rig.cameras:
            if not getattr(cam, "has_distortion", False):
                continue
            rows = np.flatnonzero((idx >= 0) & (obs.camera == cam.id))
            rows = rows[tr.valid[obs.frame[rows]]]
            if not rows.size:
                continue
            f = obs.frame[rows]
            R = quat_to_rotmat(tr.quat[f])
            X = np.einsum("nab,nb->na", R, b.points[idx[rows]]) + tr.position[f]  # p = R X + t
            normal[rows], offset[rows] = cam.plane_of(obs.reading[rows], X)
    return replace(take, observations=replace(obs, normal=normal, offset=offset))


def track_reevaluated(take, method: str = "baseline", settings: dict | None = None, passes: int = 2):
    """Track ``take`` ``passes`` times, re-evaluating distorting cameras' planes at the previous pass's poses."""
    from graphmocap.tools.track import run_method

    res = run_method(take, method, settings)
    for _ in range(passes - 1):
        take = reevaluate_planes(take, res)
        res = run_method(take, method, settings)
    return res


def is_lighthouse_rig(rig: Rig) -> bool:
    """Whether ``rig`` has Lighthouse cameras (then ``calibrate TAKE --rig`` refines the station poses)."""
    from graphmocap.core.lighthouse import is_lighthouse

    return any(is_lighthouse(c) for c in rig.cameras)


def apply_station_poses(take, refined: Rig):
    """``take`` with its Lighthouse stations moved to their poses in ``refined`` (matched by station index).

    The take's own cameras (IDs, sweeps, factory terms) are kept; only each station's pose changes, so a take
    imported with ``--stations 2,3`` gets the refined poses of stations 2 and 3 (camera IDs are kept by the
    importer, ``2·station + axis``). Its planes are re-derived from the readings by the tracker.

    Raises
    ------
    ValueError
        A station of the take that ``refined`` does not have.
    """
    from dataclasses import replace

    from graphmocap.calib.lighthouse import rig_with_station_poses, station_poses

    if take.rig is None:
        raise ValueError("apply: the take has no rig.yaml")
    have = station_poses(take.rig)
    new = station_poses(refined)
    missing = sorted(set(have) - set(new))
    if missing:
        raise ValueError(f"apply: the refined rig lacks station(s) {missing} of the take")
    return replace(take, rig=rig_with_station_poses(take.rig, {s: new[s] for s in have}))


def apply_rig_files(take_dir: str | Path, rig_path: str | Path, out: str | Path | None = None) -> Path:
    """Write the take ``take_dir`` with the station poses of the refined ``rig_path`` (``calibrate TAKE --apply``).

    With ``out`` the take folder is copied there first (``out`` must not exist); without it ``TAKE/rig.yaml``
    is rewritten in place. Returns the folder written.
    """
    import shutil

    from graphmocap.io.schema import read_rig

    take_dir = Path(take_dir)
    rig_file = take_dir / "rig.yaml"
    if not rig_file.is_file():
        raise ValueError(f"apply: {rig_file} not found")
    rig, nominal = read_rig(rig_file, display=str(rig_file))
    refined, _ = read_rig(rig_path, display=str(rig_path))
    from graphmocap.calib.lighthouse import rig_with_station_poses, station_poses

    have = station_poses(rig)
    new = station_poses(refined)
    missing = sorted(set(have) - set(new))
    if missing:
        raise ValueError(f"apply: {rig_path} lacks station(s) {missing} of {rig_file}")
    target = take_dir
    if out is not None:
        target = Path(out)
        if target.exists():
            raise ValueError(f"apply: {target} exists")
        shutil.copytree(take_dir, target)
    write_rig(rig_with_station_poses(rig, {s: new[s] for s in have}), target / "rig.yaml", nominal)
    return target


def initial_track(take, body_name: str, method: str = "batch", settings: dict | None = None) -> np.ndarray:
    """(n_frames, 7) poses ``[t, q]`` of ``body_name`` tracked with ``method`` (NaN where it has none)."""
    from graphmocap.tools.track import run_method

    res = run_method(take.with_bodies([body_name]), method, settings)
    tr = res.tracks[body_name]
    poses = np.hstack([tr.position, tr.quat])
    poses[~tr.valid] = np.nan
    return poses


def refine_stations_take(
    take,
    *,
    body: str | None = None,
    fix_cameras: Sequence[int] = (),
    init: str = "batch",
    passes: int = 1,
    settings: dict | None = None,
    **options,
):
    """Refine a Lighthouse take's station poses: track with ``init`` (the take's rig), refine, and with
    ``passes`` > 1 re-track with the refined rig and refine again from there.

    ``fix_cameras``: camera IDs whose stations are held fixed (default: the lowest station). ``options`` go to
    :func:`graphmocap.calib.lighthouse.refine_stations`. Returns ``(StationRefinement, seconds of tracking)``.
    """
    import time
    from dataclasses import replace

    from graphmocap.calib.lighthouse import refine_stations

    name = body or take.bodies[0].name
    b = take.body(name)
    fix = None
    if fix_cameras:
        st = {c.id: getattr(c, "station", None) for c in take.rig.cameras}
        unknown = sorted(int(c) for c in fix_cameras if st.get(int(c)) is None)
        if unknown:
            raise ValueError(f"calibrate: --fix names camera(s) {unknown} that are no Lighthouse sweep of the rig")
        fix = sorted({st[int(c)] for c in fix_cameras})
    t_track = 0.0
    cur = take
    res = None
    initial_rig = take.rig
    for _ in range(max(int(passes), 1)):
        t0 = time.perf_counter()
        poses = initial_track(cur, name, init, settings)
        t_track += time.perf_counter() - t0
        res = refine_stations(cur, b, poses, fix=fix, **options)
        cur = replace(take, rig=res.rig)
    assert res is not None
    if passes > 1:  # report the corrections against the initial rig
        from graphmocap.calib.lighthouse import station_poses

        p0 = station_poses(initial_rig)
        p1 = station_poses(res.rig)
        import gtsam

        for sc in res.stations:
            sc.d_position = np.array(p1[sc.station].translation() - p0[sc.station].translation())
            sc.d_rotation = np.array(gtsam.Rot3.Logmap(p0[sc.station].rotation().between(p1[sc.station].rotation())))
    return res, t_track
