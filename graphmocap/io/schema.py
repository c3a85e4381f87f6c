"""The rig and bodies schema: one reader and one writer each, for take folders and shipped configs alike.

``bodies.yaml``
    ``bodies: [{name: str, markers: {ID: [x, y, z]}}]``, marker positions in the body frame (metres).
    Marker IDs are unique across all bodies; a body needs at least 3 markers (fewer cannot fix a
    6-DoF pose). Body names must be usable as file names (``truth/<name>.tum``).
``rig.yaml``
    ``cameras: [{id, position: [x, y, z], rotation: [qx, qy, qz, qw], focal_length_px,
    principal_point_px, pixels, noise_px, nominal_range_m, max_range_m}]`` and an optional top-level
    ``max_range_m`` (default for every camera; infinite when absent). ``noise_px`` defaults to 0,
    ``nominal_range_m`` to 3.0 m (the range behind the sigma of raw readings, see
    :mod:`graphmocap.core.readings`). ``rotation`` is camera → world; as an extension it may also be a
    row-major 3×3 matrix ``[[..], [..], [..]]`` — :func:`write_rig` uses that form only when the
    quaternion would not reproduce the camera's matrix bit-exactly.

    A camera entry with ``kind: projective`` (:mod:`graphmocap.core.projective`) has instead ``id, kind,
    matrix: [[4 numbers], [4 numbers]]`` (the 2×4 ``P``, any scale), optional ``distortion: {center, scale,
    k1, k2, curve}``, ``noise`` (reading units, 1σ), ``reading_range: [min, max]``, ``nominal_range_m``,
    ``max_range_m``. Entries without ``kind`` (or ``kind: pixel``) are pixel linear cameras.

Every reader raises :class:`~graphmocap.io.errors.TakeFormatError` naming the file and the 1-based
line; unknown keys are errors.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from graphmocap.core.geometry import quat_to_rotmat, rotmat_to_quat
from graphmocap.core.lighthouse import FCAL_KEYS, KIND, FactoryCal, LighthouseCamera
from graphmocap.core.model import LinearCamera, Rig, RigidBody
from graphmocap.core.projective import DISTORTION_KEYS, PROJECTIVE_KIND, ProjectiveCamera
from graphmocap.core.readings import DEFAULT_NOMINAL_RANGE_M, nominal_range_for
from graphmocap.io.tum import QUAT_NORM_TOL
from graphmocap.io.yaml_doc import YamlDoc, YMap, YSeq, dump_yaml, kind_of

__all__ = [
    "BODIES_FILE",
    "RIG_FILE",
    "read_bodies",
    "write_bodies",
    "read_rig",
    "write_rig",
    "rig_config_yaml",
    "bodies_config_yaml",
    "write_rig_config",
    "write_bodies_config",
]

#: File names of the two schemas inside a take folder (and how their errors name them by default).
BODIES_FILE = "bodies.yaml"
RIG_FILE = "rig.yaml"

_ROT_ORTHO_TOL = 1e-9  # a 3×3 rotation in rig.yaml must be orthonormal to this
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
    doc = YamlDoc(path, BODIES_FILE if display is None else display)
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
        if not isinstance(entry, YMap):
            doc.fail(line, f"bodies[{i}] must be a mapping with name and markers, got {kind_of(entry)}")
        doc.keys(entry, f"bodies[{i}]: ", ("name", "markers"), ("normals",))
        name = entry["name"]
        nline = entry.lines["name"]
        if not isinstance(name, str) or not name.strip():
            doc.fail(nline, f"bodies[{i}]: name must be a non-empty text, got {kind_of(name)}")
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
            if not isinstance(xyz, YSeq) or len(xyz) != 3:
                doc.fail(mline, f"{where}marker {mid_i} must be [x, y, z], got {kind_of(xyz)}")
            pts.append(
                np.array([doc.as_number(x, xyz.lines[k], f"{where}marker {mid_i}[{k}]") for k, x in enumerate(xyz)])
            )
            ids.append(mid_i)
        if len(ids) < 3:
            doc.fail(entry.line, f"{where}has {len(ids)} marker(s); a body needs at least 3 to fix a 6-DoF pose")
        normals = _read_normals(doc, entry, ids, where) if "normals" in entry else None
        bodies.append(RigidBody(name, np.array(ids, dtype=np.int64), np.array(pts, dtype=float), normals))
    return tuple(bodies)


def _read_normals(doc: YamlDoc, entry: YMap, ids: list[int], where: str) -> np.ndarray:
    """The optional ``normals: {ID: [nx, ny, nz]}`` of a body: one per marker, in marker order."""
    nm = doc.mapping(entry, "normals", where)
    got: dict[int, np.ndarray] = {}
    for mid, xyz in nm.items():
        mline = nm.lines[mid]
        mid_i = doc.as_integer(mid, mline, f"{where}normal ID")
        if mid_i not in ids:
            doc.fail(mline, f"{where}normal for marker {mid_i}, which the body does not have")
        if not isinstance(xyz, YSeq) or len(xyz) != 3:
            doc.fail(mline, f"{where}normal {mid_i} must be [nx, ny, nz], got {kind_of(xyz)}")
        got[mid_i] = np.array(
            [doc.as_number(x, xyz.lines[k], f"{where}normal {mid_i}[{k}]") for k, x in enumerate(xyz)]
        )
    missing = [i for i in ids if i not in got]
    if missing:
        doc.fail(entry.lines["normals"], f"{where}normals: marker {missing[0]} has none (give one per marker)")
    return np.array([got[i] for i in ids], dtype=float)


def write_bodies(bodies: tuple[RigidBody, ...] | list[RigidBody], path: str | Path) -> None:
    """Write ``bodies.yaml`` (marker order kept, coordinates repr-exact; ``normals`` when the body has them)."""
    entries = []
    for b in bodies:
        e: dict = {
            "name": b.name,
            "markers": {int(i): [float(v) for v in p] for i, p in zip(b.marker_ids.tolist(), b.points, strict=True)},
        }
        if b.normals is not None:
            e["normals"] = {
                int(i): [float(v) for v in n] for i, n in zip(b.marker_ids.tolist(), b.normals, strict=True)
            }
        entries.append(e)
    dump_yaml({"bodies": entries}, Path(path))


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
    doc = YamlDoc(path, RIG_FILE if display is None else display)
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
        if not isinstance(c, YMap):
            doc.fail(line, f"cameras[{i}] must be a mapping, got {kind_of(c)}")
        kind = c.get("kind")
        if kind == "pixel":  # the default pixel LinearCamera, named explicitly
            kind = None
        if kind is not None and kind not in CAMERA_KINDS:
            known = ", ".join(("pixel", *CAMERA_KINDS))
            doc.fail(c.lines["kind"], f"cameras[{i}]: unknown camera kind {kind!r} (known: {known})")
        if kind is None:
            doc.keys(c, f"cameras[{i}]: ", required, optional + ("kind",))
        cid = doc.integer(c, "id", f"cameras[{i}]: ")
        if cid in seen:
            doc.fail(c.lines["id"], f"duplicate camera id {cid} (first on line {seen[cid]})")
        seen[cid] = c.lines["id"]
        where = f"camera {cid}: "
        if kind is not None:  # another camera model: its own reader (kind-keyed)
            cam, nominal[cid] = CAMERA_KINDS[kind][0](doc, c, where, max_range)
            cams.append(cam)
            continue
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


_PROJECTIVE_OPTIONAL = ("distortion", "noise", "reading_range", "nominal_range_m", "max_range_m")


def _read_projective(doc: YamlDoc, c: YMap, cid: int, where: str, max_range: float) -> ProjectiveCamera:
    """One ``kind: projective`` camera entry (see the module docstring)."""
    v = c["matrix"]
    line = c.lines["matrix"]
    if not (isinstance(v, YSeq) and len(v) == 2 and all(isinstance(r, YSeq) and len(r) == 4 for r in v)):
        doc.fail(line, f"{where}matrix must be 2×4: [[p11, p12, p13, p14], [p21, p22, p23, p24]], got {kind_of(v)}")
    P = np.array(
        [[doc.as_number(x, r.lines[k], f"{where}matrix[{j}][{k}]") for k, x in enumerate(r)] for j, r in enumerate(v)]
    )
    A = P[:, :3]
    if np.linalg.norm(np.cross(A[0], A[1])) <= 1e-12 * max(np.linalg.norm(A) ** 2, 1e-300):
        doc.fail(line, f"{where}matrix rows have parallel first three entries: no focal line")
    dist: dict[str, float] = {}
    if "distortion" in c and c["distortion"] is not None:
        dm = doc.mapping(c, "distortion", where)
        doc.keys(dm, f"{where}distortion: ", (), ("center", "scale", *DISTORTION_KEYS))
        for k in dm:
            dist[k] = doc.number(dm, k, f"{where}distortion.", positive=(k == "scale"))
    noise = doc.number(c, "noise", where, default=0.0, nonneg=True)
    lo, hi = -math.inf, math.inf
    if "reading_range" in c:
        rr = c["reading_range"]
        if not (isinstance(rr, YSeq) and len(rr) == 2):
            doc.fail(c.lines["reading_range"], f"{where}reading_range must be [min, max], got {kind_of(rr)}")
        lo, hi = (doc.as_number(x, rr.lines[k], f"{where}reading_range[{k}]") for k, x in enumerate(rr))
        if not lo < hi:
            doc.fail(c.lines["reading_range"], f"{where}reading_range needs min < max, got [{lo!r}, {hi!r}]")
    cam_range = doc.number(c, "max_range_m", where, default=max_range, positive=True, allow_inf=True)
    return ProjectiveCamera(cid, P, dist, noise, lo, hi, cam_range)


def _projective_entry(c: ProjectiveCamera, nominal: float) -> dict:
    entry: dict = {
        "id": int(c.id),
        "kind": PROJECTIVE_KIND,
        "matrix": [[float(x) for x in row] for row in c.matrix],
    }
    if c.distortion:
        entry["distortion"] = {k: float(v) for k, v in c.distortion.items()}
    entry["noise"] = float(c.noise_px)
    if math.isfinite(c.reading_min) or math.isfinite(c.reading_max):
        entry["reading_range"] = [float(c.reading_min), float(c.reading_max)]
    entry["nominal_range_m"] = float(nominal)
    return entry


def _read_rotation(doc: YamlDoc, c: YMap, where: str) -> np.ndarray:
    v = c["rotation"]
    line = c.lines["rotation"]
    if isinstance(v, YSeq) and len(v) == 4 and not any(isinstance(x, YSeq) for x in v):
        q = np.array([doc.as_number(x, v.lines[k], f"{where}rotation[{k}]") for k, x in enumerate(v)])
        qn = float(np.linalg.norm(q))
        if abs(qn - 1.0) > QUAT_NORM_TOL:
            doc.fail(line, f"{where}rotation quaternion [qx, qy, qz, qw] has norm {qn:.6g}, expected 1")
        return q  # LinearCamera turns it into R with quat_to_rotmat
    if isinstance(v, YSeq) and len(v) == 3 and all(isinstance(r, YSeq) and len(r) == 3 for r in v):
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
    doc.fail(line, f"{where}rotation must be [qx, qy, qz, qw] (or a 3×3 matrix), got {kind_of(v)}")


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
        kind = getattr(c, "kind", None)
        if kind in CAMERA_KINDS:  # another camera model: its own writer (kind-keyed)
            rot = _rotation_entry(c.rotation) if hasattr(c, "rotation") else None
            entry = CAMERA_KINDS[kind][1](c, rot, nominal_range_for(nominal_range_m, int(c.id)))
            if common is None:
                entry["max_range_m"] = float(c.max_range_m)
            cams.append(entry)
            continue
        rot = _rotation_entry(c.rotation)
        entry: dict = {
            "id": int(c.id),
            "position": [float(v) for v in c.position],
            "rotation": rot,
            "focal_length_px": float(c.focal_length_px),
            "principal_point_px": float(c.principal_point_px),
            "pixels": int(c.pixels),
            "noise_px": float(c.noise_px),
            "nominal_range_m": nominal_range_for(nominal_range_m, int(c.id)),
        }
        if common is None:
            entry["max_range_m"] = float(c.max_range_m)
        cams.append(entry)
    doc: dict = {}
    if common is not None and math.isfinite(common):
        doc["max_range_m"] = float(common)
    doc["cameras"] = cams
    dump_yaml(doc, Path(path))


def _rotation_entry(R: np.ndarray) -> list:
    """``rotation`` of a camera entry: ``[qx, qy, qz, qw]``, or the 3×3 matrix when the quaternion would not give
    the same matrix back bit-exactly."""
    q_list = [float(v) for v in rotmat_to_quat(R)]
    if np.array_equal(quat_to_rotmat(np.array(q_list)), R):
        return q_list
    return [[float(v) for v in row] for row in R]


# ------------------------------------------------------------------------- lighthouse cameras
_LH_REQUIRED = ("kind", "id", "station", "generation", "axis", "position", "rotation")
_LH_OPTIONAL = ("fcal", "noise_rad", "nominal_range_m", "max_range_m", "fov_rad")


def _read_lighthouse(doc: YamlDoc, c: YMap, where: str, max_range: float) -> tuple[LighthouseCamera, float]:
    """One ``kind: lighthouse`` entry (see :mod:`graphmocap.core.lighthouse`); returns the camera and its
    nominal range (m)."""
    doc.keys(c, where, _LH_REQUIRED, _LH_OPTIONAL)
    station = doc.integer(c, "station", where, min_value=0)
    gen = doc.integer(c, "generation", where)
    if gen not in (1, 2):
        doc.fail(c.lines["generation"], f"{where}generation must be 1 or 2, got {gen}")
    axis = doc.integer(c, "axis", where)
    if axis not in (0, 1):
        doc.fail(c.lines["axis"], f"{where}axis must be 0 or 1, got {axis}")
    position = doc.vector(c, "position", 3, where)
    rotation = _read_rotation(doc, c, where)
    terms: dict[str, float] = {}
    if "fcal" in c:
        fc = doc.mapping(c, "fcal", where)
        doc.keys(fc, f"{where}fcal: ", (), FCAL_KEYS)
        terms = {k: doc.number(fc, k, f"{where}fcal.") for k in fc}
    noise = doc.number(c, "noise_rad", where, default=0.0, nonneg=True)
    nominal = doc.number(c, "nominal_range_m", where, default=DEFAULT_NOMINAL_RANGE_M, positive=True)
    cam_range = doc.number(c, "max_range_m", where, default=max_range, positive=True, allow_inf=True)
    fov = doc.number(c, "fov_rad", where, default=float(LighthouseCamera.fov_rad), positive=True)
    cam = LighthouseCamera(
        doc.integer(c, "id", where),
        position,
        rotation,
        gen,
        axis,
        station,
        FactoryCal(**terms),
        noise,
        cam_range,
        fov,
    )
    return cam, nominal


def _write_lighthouse(c: LighthouseCamera, rot: list, nominal: float) -> dict:
    """The ``rig.yaml`` entry of a lighthouse camera (values repr-exact)."""
    return {
        "kind": KIND,
        "id": int(c.id),
        "station": int(c.station),
        "generation": int(c.generation),
        "axis": int(c.axis),
        "position": [float(v) for v in c.position],
        "rotation": rot,
        "fcal": c.fcal.as_dict(),
        "noise_rad": float(c.noise_rad),
        "nominal_range_m": float(nominal),
        "fov_rad": float(c.fov_rad),
    }


def _read_projective_kind(doc: YamlDoc, c: YMap, where: str, max_range: float) -> tuple[ProjectiveCamera, float]:
    """One ``kind: projective`` entry; returns the camera and its nominal range (m)."""
    doc.keys(c, where, ("id", "kind", "matrix"), _PROJECTIVE_OPTIONAL)
    cam = _read_projective(doc, c, doc.integer(c, "id", where), where, max_range)
    return cam, doc.number(c, "nominal_range_m", where, default=DEFAULT_NOMINAL_RANGE_M, positive=True)


def _write_projective(c: ProjectiveCamera, rot: list | None, nominal: float) -> dict:
    """The ``rig.yaml`` entry of a projective camera (it has no pose of its own: ``rot`` is unused)."""
    return _projective_entry(c, nominal)


#: Camera kinds other than the default pixel LinearCamera (``kind: pixel`` or no kind): ``kind → (reader, writer)``.
CAMERA_KINDS = {
    KIND: (_read_lighthouse, _write_lighthouse),
    PROJECTIVE_KIND: (_read_projective_kind, _write_projective),
}


# ------------------------------------------------------------------------- shipped config files
def _fmt(v: float, digits: int = 9) -> str:
    r = round(float(v), digits)
    return repr(0.0 if r == 0 else r)


def _vec(v: np.ndarray, digits: int = 9) -> str:
    return "[" + ", ".join(_fmt(x, digits) for x in v) + "]"


def rig_config_yaml(rig: Rig, header: str) -> str:
    """Rig YAML text as shipped in ``configs/rigs``: ``# header`` lines, then ``cameras: [{id, position,
    rotation: [qx, qy, qz, qw], ...}]`` rounded (positions 9 digits, quaternions 12), readable by :func:`read_rig`."""
    lines = [f"# {line}" for line in header.splitlines()] + ["cameras:"]
    for c in rig.cameras:
        lines += [
            f"  - id: {c.id}",
            f"    position: {_vec(c.position)}",
            f"    rotation: {_vec(rotmat_to_quat(c.rotation), 12)}",
            f"    focal_length_px: {_fmt(c.focal_length_px, 6)}",
            f"    principal_point_px: {_fmt(c.principal_point_px, 6)}",
            f"    pixels: {int(c.pixels)}",
            f"    noise_px: {_fmt(c.noise_px, 6)}",
        ]
        if np.isfinite(c.max_range_m):
            lines.append(f"    max_range_m: {_fmt(c.max_range_m, 6)}")
    return "\n".join(lines) + "\n"


def bodies_config_yaml(bodies: list[RigidBody], header: str) -> str:
    """Body YAML text as shipped in ``configs/bodies``: ``# header`` lines, then ``bodies: [{name, markers:
    {ID: [x, y, z]}}]`` rounded to µm, readable by :func:`read_bodies`."""
    lines = [f"# {line}" for line in header.splitlines()] + ["bodies:"]
    for b in bodies:
        lines += [f"  - name: {b.name}", "    markers:"]
        lines += [f"      {int(i)}: {_vec(p, 6)}" for i, p in zip(b.marker_ids, b.points, strict=True)]
    return "\n".join(lines) + "\n"


def write_rig_config(rig: Rig, path: str | Path, header: str) -> Path:
    """Write :func:`rig_config_yaml` to ``path`` (parent folders created); returns the path."""
    return _write_text(rig_config_yaml(rig, header), Path(path))


def write_bodies_config(bodies: list[RigidBody], path: str | Path, header: str) -> Path:
    """Write :func:`bodies_config_yaml` to ``path`` (parent folders created); returns the path."""
    return _write_text(bodies_config_yaml(bodies, header), Path(path))


def _write_text(text: str, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path
