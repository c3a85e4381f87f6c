"""libsurvive playback files (``.rec.gz`` + ``.rec.gz.json``) → take folders, and the same format written back.

What is read
------------
``REC.rec.gz`` (gzip text, one event per line ``<host time s> <device> <TYPE> ...``):

* ``<dev> CONFIG {json}``: the device: ``lighthouse_config.modelPoints`` / ``modelNormals`` (photodiodes in
  the tracking reference frame) and ``head`` (``plus_x``, ``plus_z``, ``position``: libsurvive's pose
  frame in that frame; identity when absent). Points and normals are taken into the head frame,
  ``p_head = Hᵀ(p − position)`` with ``H = [plus_x, plus_z × plus_x, plus_z]``, so tracks compare directly
  with the ``POSE`` lines.
* ``<dev> A sensor acode timecode length angle lh`` (LH1; axis = ``acode & 1``) and
  ``<dev> B channel sensor timecode plane angle`` (LH2; ``channel`` is a station's ``mode``).
* ``<dev> POSE x y z qw qx qy qz``: libsurvive's own solution; kept as ``reference/<dev>.tum`` and never
  given to a tracker.
* Every other line type (IMU ``i``, raw ``W``/``Y``/``C``/``L``/``R`` light, ``LH_POSE``, logs) is skipped.

``REC.rec.gz.json`` (libsurvive's configuration; its top level has no braces and omits some commas,
which are put back): ``lighthouseN`` blocks with ``index``, ``mode``, ``pose`` (station → world,
``x y z qw qx qy qz``) and the factory calibration ``fcal<term>`` (two values, one per axis).

What is written (a take folder: see :mod:`graphmocap.io.take_io`)
------------------------------------------------------------------
* ``rig.yaml``: one ``kind: lighthouse`` camera per sweep, ID ``2·station + axis`` whatever stations are
  kept, the station's pose, its ``fcal`` terms, ``noise_rad`` (default :data:`DEFAULT_NOISE_RAD`);
* ``bodies.yaml``: one body per device, marker ID ``100·device index + sensor`` (device index = order of
  ``--devices``, else of the CONFIG lines), head frame, ``normals`` kept;
* ``observations.csv`` in the raw form ``frame,time,camera,marker,u``: ``u`` the angle (rad), ``time``
  the hit's own measurement time from its timecode (:func:`graphmocap.core.lighthouse.unwrap_timecodes`:
  unwrapped with the host time as a guide, mapped onto the host clock; lines that disagree with their
  host time by more than 0.25 s are dropped and counted), frame ``k = ⌊(time − start)·rate⌋`` so every
  plane's time is at or after its frame time (``start`` = the first kept hit, floored to the frame grid);
  default rate :data:`DEFAULT_RATE_HZ` (30 Hz LH1: each sweep of two stations comes at 30 Hz; 50 Hz LH2:
  one rotor turn);
* ``reference/<dev>.tum``: the ``POSE`` lines on the host clock (repeated host times: the last kept);
* ``take.yaml`` ``meta``: source, generation, stations, devices, the line counts of what was dropped.

Faults: a cut-off gzip stream gives one warning with the number of lines read and a take of what was
read; malformed lines are counted, one warning per kind with the first ``file:line``; an unknown device or
station (``--devices``, ``--stations``) is a :class:`SurviveError` (nothing is written); hits with a
non-finite angle, an unknown sensor or an unknown channel are dropped and counted.
"""

from __future__ import annotations

import gzip
import json
import math
import re
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from graphmocap.core.geometry import quat_to_rotmat, rotmat_to_quat
from graphmocap.core.lighthouse import FCAL_KEYS, FactoryCal, LighthouseCamera, unwrap_timecodes
from graphmocap.core.model import Observations, Rig, RigidBody, Take
from graphmocap.core.readings import planes_from_readings

__all__ = [
    "DEFAULT_RATE_HZ",
    "DEFAULT_NOISE_RAD",
    "MARKER_STRIDE",
    "REFERENCE_DIR",
    "SurviveError",
    "SurviveStation",
    "ImportedRecording",
    "read_survive_config",
    "import_survive",
    "write_imported",
    "write_recording",
]

#: Default frame rate per generation (Hz).
DEFAULT_RATE_HZ = {1: 30.0, 2: 50.0}
#: Default angle noise written to rig.yaml (rad, 1σ); the smoothers' ``plane_sigma_scale: auto`` rescales it.
DEFAULT_NOISE_RAD = 5e-4
#: Marker ID = MARKER_STRIDE · device index + sensor.
MARKER_STRIDE = 100
#: Folder of the recording's own poses inside the take.
REFERENCE_DIR = "reference"  # = graphmocap.io.take_io.REFERENCE_DIR
_TIMECODE_TOL_S = 0.25


class SurviveError(ValueError):
    """A recording that cannot be imported as asked (unknown device or station, no hits, bad config)."""


@dataclass(frozen=True)
class SurviveStation:
    """A base station of the config: index, LH2 channel, pose (station → world), calibration per axis."""

    index: int
    mode: int
    position: np.ndarray
    rotation: np.ndarray
    fcal: tuple[FactoryCal, FactoryCal]


@dataclass
class ImportedRecording:
    """What :func:`import_survive` read.

    Attributes
    ----------
    take : Take (raw angle readings in ``take.observations.reading``)
    reference : device name → (times (P,), poses (P, 7) ``[tx, ty, tz, qx, qy, qz, qw]``)
    warnings : one text per problem kind (cut-off stream, malformed lines, dropped hits)
    counts : what was read and dropped, by kind
    """

    take: Take
    reference: dict[str, tuple[np.ndarray, np.ndarray]]
    warnings: list[str] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)


# ----------------------------------------------------------------------------------------------- config
def _config_json(text: str) -> dict:
    """libsurvive's config text as a dict (its top level lacks the braces and commas between blocks)."""
    body = text.strip()
    try:
        return json.loads(body)
    except json.JSONDecodeError:
        pass
    if not body.startswith("{"):
        body = "{" + body + "}"
    body = re.sub(r'(["\]}\d])\s*\n(\s*")', r"\1,\n\2", body)  # a value ends, the next key starts: a comma
    return json.loads(body)


def read_survive_config(path: str | Path) -> dict[int, SurviveStation]:
    """The stations of a libsurvive config file, by index.

    Raises
    ------
    SurviveError
        Unreadable JSON, or a station block without a usable ``pose``.
    """
    path = Path(path)
    try:
        doc = _config_json(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SurviveError(f"{path}: config file not found (give --config)") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        line = getattr(exc, "lineno", None)
        raise SurviveError(f"{path}:{line or 1}: not a libsurvive config ({exc})") from None
    out: dict[int, SurviveStation] = {}
    for key, blk in doc.items():
        m = re.fullmatch(r"lighthouse(\d+)", key)
        if not m or not isinstance(blk, dict):
            continue
        try:
            idx = int(blk.get("index", m.group(1)))
            pose = [float(v) for v in blk["pose"]]
            if len(pose) != 7 or not all(math.isfinite(v) for v in pose):
                raise ValueError("pose must be 7 finite numbers")
            cal = []
            for a in (0, 1):
                cal.append(FactoryCal(**{k: float(blk.get(f"fcal{k}", ["0", "0"])[a]) for k in FCAL_KEYS}))
            q = np.array([pose[4], pose[5], pose[6], pose[3]])  # [qx, qy, qz, qw] from x y z qw qx qy qz
            if np.linalg.norm(q) < 1e-9:
                raise ValueError("zero quaternion")
            out[idx] = SurviveStation(idx, int(blk.get("mode", idx)), np.array(pose[:3]), quat_to_rotmat(q), tuple(cal))
        except (KeyError, ValueError, TypeError, IndexError) as exc:
            raise SurviveError(f"{path}: station block {key!r}: {exc}") from None
    return out


# ----------------------------------------------------------------------------------------------- reading
@dataclass
class _Issues:
    """Malformed-line counts per kind with the first line of each."""

    display: str
    counts: dict[str, list[int]] = field(default_factory=dict)

    def add(self, kind: str, line: int) -> None:
        c = self.counts.setdefault(kind, [0, line])
        c[0] += 1

    def messages(self) -> list[str]:
        return [
            f"{self.display}:{first}: {n} malformed {kind} line(s) skipped (first here)"
            for kind, (n, first) in self.counts.items()
        ]


def _read_lines(path: Path, display: str, warns: list[str]):
    """Yield ``(line number, text)``; a cut-off gzip stream ends the iteration with one warning."""
    n = 0
    opener = gzip.open if path.suffix == ".gz" else open
    try:
        with opener(path, "rt", encoding="utf-8", errors="replace") as fh:
            for n, text in enumerate(fh, 1):  # noqa: B007 - n is read after the loop
                yield n, text
    except (EOFError, zlib.error, gzip.BadGzipFile) as exc:
        warns.append(f"{display}: the gzip stream is cut off after {n} lines ({exc}); importing what was read")


def _parse(path: Path, display: str, warns: list[str]) -> dict:
    hits: dict[str, list] = {}  # device → [(line, host, station-or-channel, axis, sensor, timecode, angle)]
    configs: dict[str, tuple[int, dict]] = {}
    poses: dict[str, list] = {}
    issues = _Issues(display)
    gens: set[int] = set()
    n_lines = 0
    first_host: float | None = None  # the recording's start (host clock of its first line)
    for ln, text in _read_lines(path, display, warns):
        n_lines = ln
        parts = text.split()
        if len(parts) < 3:
            if parts:
                issues.add("short", ln)
            continue
        kind = parts[2]
        if first_host is None:
            try:
                first_host = float(parts[0]) if math.isfinite(float(parts[0])) else None
            except ValueError:
                pass
        if kind not in ("A", "B", "POSE", "CONFIG"):
            continue
        dev = parts[1]
        try:
            host = float(parts[0])
            if not math.isfinite(host):
                raise ValueError
            if kind == "A":  # sensor acode timecode length angle lh
                if len(parts) != 9:
                    raise ValueError
                sensor, acode, tc = int(parts[3]), int(parts[4]), int(parts[5])
                angle, lh = float(parts[7]), int(parts[8])
                hits.setdefault(dev, []).append((ln, host, lh, acode & 1, sensor, tc, angle))
                gens.add(1)
            elif kind == "B":  # channel sensor timecode plane angle
                if len(parts) != 8:
                    raise ValueError
                ch, sensor, tc, plane, angle = (
                    int(parts[3]),
                    int(parts[4]),
                    int(parts[5]),
                    int(parts[6]),
                    float(parts[7]),
                )
                if plane not in (0, 1):
                    raise ValueError
                hits.setdefault(dev, []).append((ln, host, ch, plane, sensor, tc, angle))
                gens.add(2)
            elif kind == "POSE":
                if len(parts) != 10:
                    raise ValueError
                v = [float(x) for x in parts[3:10]]
                if not all(math.isfinite(x) for x in v):
                    raise ValueError
                poses.setdefault(dev, []).append((host, *v))
            else:  # CONFIG
                body = text.split("CONFIG", 1)[1]
                cfg = json.loads(body)
                lc = cfg["lighthouse_config"]
                pts = np.asarray(lc["modelPoints"], float).reshape(-1, 3)
                nrm = np.asarray(lc.get("modelNormals", np.zeros_like(pts)), float).reshape(-1, 3)
                if pts.shape != nrm.shape or not np.all(np.isfinite(pts)):
                    raise ValueError
                configs.setdefault(dev, (ln, cfg))
        except (ValueError, KeyError, TypeError, IndexError, json.JSONDecodeError):
            issues.add(kind, ln)
            continue
        if kind in ("A", "B") and not (0 <= hits[dev][-1][5] < (1 << 32)):
            hits[dev].pop()
            issues.add(kind, ln)
    return {
        "hits": hits,
        "configs": configs,
        "poses": poses,
        "issues": issues,
        "gens": gens,
        "lines": n_lines,
        "start": first_host or 0.0,
    }


def _head_frame(cfg: dict) -> tuple[np.ndarray, np.ndarray]:
    """``(H, position)`` of the CONFIG ``head`` block (identity when absent)."""
    head = cfg.get("head")
    if not head:
        v = cfg.get("trackref_from_head")  # the Vive HMD: [qx, qy, qz, qw, x, y, z] (libsurvive's order)
        if v is not None and len(v) == 7:
            return quat_to_rotmat(np.asarray(v[:4], float)), np.asarray(v[4:], float)
        return np.eye(3), np.zeros(3)
    px = np.asarray(head["plus_x"], float)
    pz = np.asarray(head["plus_z"], float)
    H = np.stack([px, np.cross(pz, px), pz], axis=1)  # columns plus_x, plus_y = plus_z × plus_x, plus_z
    return H, np.asarray(head.get("position", [0, 0, 0]), float)


def _device_body(name: str, index: int, cfg: dict) -> RigidBody:
    lc = cfg["lighthouse_config"]
    pts = np.asarray(lc["modelPoints"], float).reshape(-1, 3)
    nrm = np.asarray(lc.get("modelNormals", np.zeros_like(pts)), float).reshape(-1, 3)
    H, pos = _head_frame(cfg)
    p_head = (pts - pos) @ H  # p_head = Hᵀ(p − position)
    n_head = nrm @ H
    nn = np.linalg.norm(n_head, axis=1, keepdims=True)
    n_head = np.where(nn > 0, n_head / np.where(nn > 0, nn, 1.0), 0.0)
    return RigidBody(name, MARKER_STRIDE * index + np.arange(len(pts)), p_head, n_head)


def _names(text: Sequence[str] | str | None) -> list[str] | None:
    if text is None:
        return None
    items = text.split(",") if isinstance(text, str) else list(text)
    return [str(s).strip() for s in items if str(s).strip()]


def import_survive(
    rec: str | Path,
    *,
    config: str | Path | None = None,
    devices: Sequence[str] | str | None = None,
    stations: Sequence[int] | str | None = None,
    span: tuple[float, float] | None = None,
    rate_hz: float | None = None,
    noise_rad: float = DEFAULT_NOISE_RAD,
) -> ImportedRecording:
    """Read a libsurvive recording into a take (see the module docstring).

    Parameters
    ----------
    rec : the ``.rec.gz`` (or plain text) recording
    config : its libsurvive config (default ``rec`` + ``.json``)
    devices : device names to keep (default: every device with a CONFIG line and hits)
    stations : station indices to keep (default: all of the config)
    span : ``(start, end)`` seconds from the start of the recording (the host time of its first line) to keep
    rate_hz : frame rate (default :data:`DEFAULT_RATE_HZ` of the generation)
    noise_rad : angle noise written to the rig (rad)

    Raises
    ------
    SurviveError
        Unknown device or station, no sweep hits, a bad config or span.
    """
    rec = Path(rec)
    display = str(rec)
    if not rec.is_file():
        raise SurviveError(f"{display}: recording not found")
    cfg_path = Path(config) if config is not None else rec.with_name(rec.name + ".json")
    all_stations = read_survive_config(cfg_path)
    if not all_stations:
        raise SurviveError(f"{cfg_path}: no lighthouseN station blocks")
    if span is not None and not (math.isfinite(span[0]) and math.isfinite(span[1]) and span[1] > span[0]):
        raise SurviveError(f"--span must be START,END with END > START, got {span[0]},{span[1]}")
    warns: list[str] = []
    parsed = _parse(rec, display, warns)
    warns.extend(parsed["issues"].messages())
    counts: dict[str, int] = {"lines_read": parsed["lines"]}
    for kind, (n, _) in parsed["issues"].counts.items():
        counts[f"malformed_{kind}"] = n
    gens = parsed["gens"]
    if not gens:
        raise SurviveError(f"{display}: no sweep hits (A or B lines) in {parsed['lines']} lines")
    if len(gens) > 1:
        raise SurviveError(f"{display}: both LH1 (A) and LH2 (B) sweep lines; one generation per recording")
    gen = gens.pop()
    if span is not None:  # seconds from the start of the recording (its first line's host time)
        span = (span[0] + parsed["start"], span[1] + parsed["start"])

    # devices: with a CONFIG and hits, in CONFIG order
    configs = parsed["configs"]
    known = [d for d in sorted(configs, key=lambda d: configs[d][0]) if d in parsed["hits"]]
    want = _names(devices)
    if want is not None:
        for d in want:
            if d not in known:
                raise SurviveError(
                    f"{display}: unknown device {d!r} (devices with a CONFIG and sweep hits: {', '.join(known) or 'none'})"
                )
        known = want
    if not known:
        raise SurviveError(f"{display}: no device has both a CONFIG line and sweep hits")
    orphans = sorted(set(parsed["hits"]) - set(configs))
    for d in orphans:
        warns.append(f"{display}: {len(parsed['hits'][d])} hits of device {d!r} dropped: it has no CONFIG line")
        counts[f"hits_without_config_{d}"] = len(parsed["hits"][d])

    st_want = _names(stations if stations is None or isinstance(stations, str) else [str(s) for s in stations])
    if st_want is not None:
        try:
            st_idx = [int(s) for s in st_want]
        except ValueError:
            raise SurviveError(f"--stations must be station indices, got {','.join(st_want)}") from None
        for s in st_idx:
            if s not in all_stations:
                raise SurviveError(
                    f"{cfg_path}: unknown station {s} (stations: {', '.join(map(str, sorted(all_stations)))})"
                )
        kept = {s: all_stations[s] for s in sorted(set(st_idx))}
    else:
        kept = dict(sorted(all_stations.items()))
    by_channel = {st.mode: st.index for st in all_stations.values()}

    bodies = [_device_body(d, i, configs[d][1]) for i, d in enumerate(known)]
    cams = [
        LighthouseCamera(2 * st.index + a, st.position, st.rotation, gen, a, st.index, st.fcal[a], noise_rad)
        for st in kept.values()
        for a in (0, 1)
    ]
    rig = Rig(tuple(cams))

    cols: dict[str, list] = {k: [] for k in ("time", "camera", "marker", "angle")}
    fits = {}
    dropped = {
        "timecode": 0,
        "nonfinite_angle": 0,
        "unknown_sensor": 0,
        "unknown_station": 0,
        "span": 0,
        "station_not_kept": 0,
    }
    for di, (dev, body) in enumerate(zip(known, bodies, strict=True)):
        h = np.array(parsed["hits"][dev], dtype=float).reshape(-1, 7)
        host, ref, axis, sensor, tc, angle = h[:, 1], h[:, 2].astype(np.int64), h[:, 3], h[:, 4], h[:, 5], h[:, 6]
        t, ok, fit = unwrap_timecodes(tc, host, _TIMECODE_TOL_S)
        fits[dev] = {"offset_s": fit[0], "rate": fit[1]}
        dropped["timecode"] += int((~ok).sum())
        st = ref if gen == 1 else np.array([by_channel.get(int(c), -1) for c in ref], np.int64)
        unknown_st = ~np.isin(st, list(all_stations))
        dropped["unknown_station"] += int((ok & unknown_st).sum())
        ok &= ~unknown_st
        fin = np.isfinite(angle)
        dropped["nonfinite_angle"] += int((ok & ~fin).sum())
        ok &= fin
        bad_sensor = (sensor < 0) | (sensor >= body.n_markers)
        dropped["unknown_sensor"] += int((ok & bad_sensor).sum())
        ok &= ~bad_sensor
        not_kept = ~np.isin(st, list(kept))
        dropped["station_not_kept"] += int((ok & not_kept).sum())
        ok &= ~not_kept
        if span is not None:
            out = (t < span[0]) | (t > span[1])
            dropped["span"] += int((ok & out).sum())
            ok &= ~out
        cols["time"].append(t[ok])
        cols["camera"].append(2 * st[ok] + axis[ok].astype(np.int64))
        cols["marker"].append(MARKER_STRIDE * di + sensor[ok].astype(np.int64))
        cols["angle"].append(angle[ok])
    for k, v in dropped.items():
        counts[f"dropped_{k}"] = v
    msgs = {
        "timecode": "hits whose timecode disagrees with the host time (> 0.25 s)",
        "nonfinite_angle": "hits with a non-finite angle",
        "unknown_sensor": "hits of a sensor the device's CONFIG does not have",
        "unknown_station": "hits of a station (LH1 lh / LH2 channel) the config does not have",
    }
    for k, text in msgs.items():
        if dropped[k]:
            warns.append(f"{display}: {dropped[k]} {text} dropped")
    time = np.concatenate(cols["time"])
    if time.size == 0:
        raise SurviveError(f"{display}: no sweep hits left (span, stations or devices keep none)")
    order = np.argsort(time, kind="stable")
    time = time[order]
    camera = np.concatenate(cols["camera"])[order]
    marker = np.concatenate(cols["marker"])[order]
    angle = np.concatenate(cols["angle"])[order]
    counts["hits"] = int(time.size)

    rate = float(rate_hz) if rate_hz is not None else DEFAULT_RATE_HZ[gen]
    if not (math.isfinite(rate) and rate > 0):
        raise SurviveError(f"--rate must be positive, got {rate}")
    start = math.floor(time[0] * rate) / rate
    frame = np.floor((time - start) * rate).astype(np.int64)  # k = ⌊(t − start)·rate⌋
    frame -= (start + frame / rate > time).astype(np.int64)  # rounding: keep t ≥ t_k
    frame = np.maximum(frame, 0)
    n_frames = int(frame[-1]) + 1
    normal, offset, sigma = planes_from_readings(rig, camera, angle)
    obs = Observations(frame, time, camera, marker, normal, offset, sigma, angle)

    reference: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for dev in known:
        rows = parsed["poses"].get(dev)
        if not rows:
            continue
        arr = np.array(rows, float)
        tt, p = arr[:, 0], arr[:, 1:]
        if span is not None:
            keep = (tt >= span[0]) & (tt <= span[1])
            tt, p = tt[keep], p[keep]
        order = np.argsort(tt, kind="stable")
        tt, p = tt[order], p[order]
        last = np.append(np.diff(tt) > 0, True) if tt.size else np.zeros(0, bool)  # repeated host times: the last
        tt, p = tt[last], p[last]
        quat = p[:, [4, 5, 6, 3]]  # [qx, qy, qz, qw] from qw qx qy qz
        quat /= np.linalg.norm(quat, axis=1, keepdims=True)
        if tt.size:
            reference[dev] = (tt, np.concatenate([p[:, :3], quat], axis=1))
    meta = {
        "source": "libsurvive",
        "recording": rec.name,
        "generation": gen,
        "stations": [int(s) for s in kept],
        "devices": list(known),
        "timecode_fit": fits,
        "counts": counts,
    }
    take = Take(rate, n_frames, start, tuple(bodies), obs, rig, {}, meta)
    return ImportedRecording(take, reference, warns, counts)


def write_imported(imp: ImportedRecording, out: str | Path) -> Path:
    """Write an imported recording as a take folder with ``reference/<dev>.tum``; returns the folder."""
    from graphmocap.io.take_io import write_take
    from graphmocap.io.tum import write_tum

    out = Path(out)
    write_take(imp.take, out, readings=imp.take.observations.reading)
    rdir = out / REFERENCE_DIR
    if rdir.is_dir():
        for f in rdir.glob("*.tum"):
            if f.stem not in imp.reference:
                f.unlink()
    for name, (tt, poses) in imp.reference.items():
        write_tum(rdir / f"{name}.tum", tt, poses)
    return out


# ----------------------------------------------------------------------------------------------- writing
def _config_text(stations: Sequence, generation: int) -> str:
    """libsurvive's config layout: top-level keys without braces, station blocks without commas between."""
    head = ['"v":"0",', f'"lighthouse-gen":"{generation}",', f'"lighthousecount":"{len(stations)}"']
    blocks = []
    for st in stations:
        q = rotmat_to_quat(st.rotation)
        pose = [*st.position.tolist(), q[3], q[0], q[1], q[2]]  # x y z qw qx qy qz
        lines = [f'"lighthouse{st.index}":{{', f'"index":"{st.index}",', f'"mode":"{st.mode}",']
        lines.append('"pose":[' + ",".join(f'"{v!r}"' for v in map(float, pose)) + "],")
        for k in FCAL_KEYS:
            lines.append(f'"fcal{k}":[' + ",".join(f'"{float(getattr(c, k))!r}"' for c in st.fcal) + "],")
        lines.append('"OOTXSet":"1",')
        lines.append('"PositionSet":"1"')
        lines.append("}")
        blocks.append("\n".join(lines))
    return "\n".join(head) + "\n" + "\n".join(blocks) + "\n"


def write_recording(rec, path: str | Path) -> tuple[Path, Path]:
    """Write a :class:`graphmocap.sim.lighthouse.SimRecording` as ``path`` (gzip text) and ``path.json``.

    Lines: the CONFIG of each device (head block and modelPoints in its tracking reference frame), then
    the sweep hits (``A`` for LH1 with ``acode = axis``, ``B`` for LH2 with ``channel = mode``) and the
    ``POSE`` stream, merged by host time. Values are written repr-exact.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    configs: list[str] = []
    events: list[tuple[float, int, str]] = []
    for dev in rec.devices:
        H = dev.head_matrix()
        pts = dev.points @ H.T + dev.head_position  # tracking reference = H·p_head + position
        nrm = dev.normals @ H.T
        cfg = {
            "device_class": "sim",
            "head": {
                "plus_x": [float(v) for v in dev.head_plus_x],
                "plus_z": [float(v) for v in dev.head_plus_z],
                "position": [float(v) for v in dev.head_position],
            },
            "lighthouse_config": {"modelPoints": pts.tolist(), "modelNormals": nrm.tolist()},
        }
        configs.append(f"{0.0:.6f} {dev.name} CONFIG {json.dumps(cfg)}")
    mode = {st.index: st.mode for st in rec.stations}
    h = rec.hits
    for i in range(h["time"].shape[0]):
        dev = rec.devices[int(h["device"][i])].name
        host, tc, ang = float(h["host"][i]), int(h["timecode"][i]), float(h["angle"][i])
        s, a, sensor = int(h["station"][i]), int(h["axis"][i]), int(h["sensor"][i])
        if rec.generation == 1:
            text = f"{host:.6f} {dev} A {sensor} {a} {tc} 0.000005 {ang!r} {s}"
        else:
            text = f"{host:.6f} {dev} B {mode[s]} {sensor} {tc} {a} {ang!r}"
        events.append((host, 0, text))
    for name, (tt, poses) in rec.poses.items():
        for t, p in zip(tt.tolist(), poses.tolist(), strict=True):
            vals = [p[0], p[1], p[2], p[6], p[3], p[4], p[5]]  # x y z qw qx qy qz
            events.append((t, 1, f"{t:.6f} {name} POSE " + " ".join(repr(float(v)) for v in vals)))
    events.sort(key=lambda e: (e[0], e[1]))
    with gzip.open(path, "wt", encoding="utf-8") as fh:
        fh.write(f"{0.0:.6f} INFO LOG simulated by graphmocap.sim.lighthouse\n")
        for text in configs:
            fh.write(text + "\n")
        for _, _, text in events:
            fh.write(text + "\n")
    cfg_path = path.with_name(path.name + ".json")
    cfg_path.write_text(_config_text(rec.stations, rec.generation), encoding="utf-8")
    return path, cfg_path
