"""Simulated SteamVR Lighthouse recordings: stations, photodiode devices, sweep hits (pure numpy).

What :func:`simulate_lighthouse` makes is what a libsurvive playback file holds (the text is written by
:func:`graphmocap.io.survive.write_recording`): every sweep hit of a visible photodiode with its own
measurement time, the angle under the full factory calibration model
(:func:`graphmocap.core.lighthouse.reproject_angle`) plus Gaussian noise, the device's 32-bit 48 MHz
timecode (it wraps), the batched host time of the line, and the device's true pose as the recording's
``POSE`` stream.

Timing (as the hardware does it, to the level that matters here)
----------------------------------------------------------------
* LH1: the rotors spin at 60 Hz and the stations take turns: slot ``j`` of 1/120 s belongs to station
  ``(j // 2) mod S`` and axis ``j mod 2``; a hit at angle ``θ`` comes ``(θ + π/2)/(2π·60)`` s into the slot.
* LH2: station ``s`` spins at ``48e6 / (959000 + 1000·mode)`` Hz (about 50 Hz); in rotation ``k`` plane
  ``p`` hits at ``(k + (θ + π/2)/(2π) + p/3) / f``.

A photodiode sees a sweep when the station's :meth:`~graphmocap.core.lighthouse.LighthouseCamera.reading_of`
says so and its normal faces the station within ``max_incidence_deg``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from graphmocap.core.geometry import rotmat_to_quat, so3_exp
from graphmocap.core.lighthouse import TICKS_PER_SECOND, FactoryCal, LighthouseCamera
from graphmocap.core.model import RigidBody

__all__ = [
    "SimStation",
    "SimDevice",
    "SimRecording",
    "lighthouse_stations",
    "sphere_device",
    "static_motion",
    "sway_motion",
    "simulate_lighthouse",
    "TYPICAL_FCAL",
]

#: Factory calibration terms of the same size as real stations' (axis 0, axis 1) per generation.
TYPICAL_FCAL = {
    1: (
        FactoryCal(phase=0.0586, tilt=0.0013, curve=-0.0019, gibpha=2.89, gibmag=0.0047),
        FactoryCal(phase=0.0622, tilt=0.0001, curve=-0.0036, gibpha=0.024, gibmag=-0.0040),
    ),
    2: (
        FactoryCal(
            phase=0.0, tilt=-0.0471, curve=0.1548, gibpha=2.369, gibmag=-0.0044, ogeephase=0.4766, ogeemag=-0.1766
        ),
        FactoryCal(
            phase=-0.0074, tilt=0.0460, curve=0.3264, gibpha=2.715, gibmag=-0.0036, ogeephase=0.9653, ogeemag=-0.2190
        ),
    ),
}

Motion = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class SimStation:
    """A base station: index, LH2 channel (``mode``), pose (station → world), calibration of both axes."""

    index: int
    mode: int
    position: np.ndarray
    rotation: np.ndarray
    fcal: tuple[FactoryCal, FactoryCal] = (FactoryCal(), FactoryCal())

    def cameras(self, generation: int, noise_rad: float = 0.0) -> list[LighthouseCamera]:
        """Its two sweeps as cameras (IDs ``2·index + axis``)."""
        return [
            LighthouseCamera(
                2 * self.index + a, self.position, self.rotation, generation, a, self.index, self.fcal[a], noise_rad
            )
            for a in (0, 1)
        ]


@dataclass(frozen=True)
class SimDevice:
    """A tracked device: photodiodes in the *head* frame (libsurvive's pose frame) and its motion.

    Attributes
    ----------
    name : device name (``T20``, ``KN0``, ...)
    points, normals : (S, 3) photodiode positions (m) and unit facing directions, head frame
    motion : ``times (N,) → (R (N, 3, 3), t (N, 3))``, head → world
    head_position, head_plus_x, head_plus_z : where the head frame sits in the device's tracking reference
        frame (libsurvive's CONFIG ``head`` block): the file's ``modelPoints`` are ``H·p + head_position``
        with ``H = [plus_x, plus_z × plus_x, plus_z]``.
    """

    name: str
    points: np.ndarray
    normals: np.ndarray
    motion: Motion
    head_position: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, -0.01092]))
    head_plus_x: np.ndarray = field(default_factory=lambda: np.array([-1.0, 0.0, 0.0]))
    head_plus_z: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, -1.0]))

    def head_matrix(self) -> np.ndarray:
        """``H`` (3, 3): head → tracking-reference rotation, columns ``plus_x, plus_z × plus_x, plus_z``."""
        px, pz = np.asarray(self.head_plus_x, float), np.asarray(self.head_plus_z, float)
        return np.stack([px, np.cross(pz, px), pz], axis=1)

    def body(self, first_id: int = 0) -> RigidBody:
        """The device as a body (marker ID ``first_id + sensor``, normals kept)."""
        return RigidBody(self.name, first_id + np.arange(len(self.points)), self.points, self.normals)


@dataclass
class SimRecording:
    """A simulated recording (see the module docstring).

    Attributes
    ----------
    generation : 1 or 2
    stations : list of SimStation
    devices : list of SimDevice
    hits : dict of (H,) arrays sorted by ``host``: ``time`` (true s), ``host`` (s), ``device`` (index into
        ``devices``), ``station``, ``axis``, ``sensor``, ``angle`` (rad), ``timecode`` (uint32 ticks)
    poses : dict device name → (times (P,), poses (P, 7) ``[tx, ty, tz, qx, qy, qz, qw]``, head → world)
    """

    generation: int
    stations: list[SimStation]
    devices: list[SimDevice]
    hits: dict[str, np.ndarray]
    poses: dict[str, tuple[np.ndarray, np.ndarray]]

    def truth_at(self, name: str, times: np.ndarray) -> np.ndarray:
        """(N, 7) true poses ``[tx, ty, tz, qx, qy, qz, qw]`` of device ``name`` at ``times``."""
        dev = next(d for d in self.devices if d.name == name)
        R, t = dev.motion(np.asarray(times, float).reshape(-1))
        return np.concatenate([t, rotmat_to_quat(R)], axis=1)


def _look_at(position: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Station → world rotation whose −Z axis points from ``position`` at ``target`` (X horizontal)."""
    fwd = target - position
    fwd = fwd / np.linalg.norm(fwd)
    z = -fwd
    x = np.cross([0.0, 0.0, 1.0], z)
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def lighthouse_stations(
    generation: int, n: int = 2, *, radius_m: float = 2.5, height_m: float = 2.0, target: Sequence[float] = (0, 0, 0)
) -> list[SimStation]:
    """``n`` stations on a circle of ``radius_m`` at ``height_m``, looking at ``target``, with
    :data:`TYPICAL_FCAL` terms (varied per station) and LH2 channels ``2·index + 1``."""
    out = []
    tgt = np.asarray(target, float)
    for i in range(n):
        a = 2 * np.pi * i / n + 0.3
        pos = np.array([radius_m * np.cos(a), radius_m * np.sin(a), height_m])
        base = TYPICAL_FCAL[generation]
        sign = 1.0 if i % 2 == 0 else -0.7
        fcal = tuple(
            FactoryCal(**{k: v * (sign if k != "gibpha" else 1.0) for k, v in c.as_dict().items()}) for c in base
        )
        out.append(SimStation(i, 2 * i + 1, pos, _look_at(pos, tgt), fcal))  # type: ignore[arg-type]
    return out


def sphere_device(name: str, n_sensors: int, radius_m: float, rng: np.random.Generator, motion: Motion) -> SimDevice:
    """Photodiodes spread over a sphere of ``radius_m`` (a golden-angle spiral, jittered), facing outwards."""
    k = np.arange(n_sensors) + 0.5
    z = 1 - 2 * k / n_sensors
    phi = k * np.pi * (3 - np.sqrt(5)) + rng.uniform(-0.1, 0.1, n_sensors)
    d = np.stack([np.sqrt(1 - z * z) * np.cos(phi), np.sqrt(1 - z * z) * np.sin(phi), z], axis=1)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return SimDevice(name, np.round(d * radius_m, 6), d, motion)


def static_motion(position: Sequence[float], rotvec: Sequence[float] = (0.0, 0.0, 0.0)) -> Motion:
    """A device at rest: head → world rotation ``exp(rotvec)``, translation ``position`` (m)."""
    R0, p0 = so3_exp(np.asarray(rotvec, float)), np.asarray(position, float)

    def motion(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = np.asarray(t).reshape(-1).shape[0]
        return np.broadcast_to(R0, (n, 3, 3)).copy(), np.broadcast_to(p0, (n, 3)).copy()

    return motion


def sway_motion(
    position: Sequence[float], amplitude_m: Sequence[float], freq_hz: float, rot_amp_rad: float = 0.3
) -> Motion:
    """A smooth sway: ``t ↦ p0 + a·sin(2π f t)``, rotating about a tilted axis by ``rot_amp·sin(2π f t)``."""
    p0, amp = np.asarray(position, float), np.asarray(amplitude_m, float)
    axis = np.array([0.3, 0.5, 0.8]) / np.linalg.norm([0.3, 0.5, 0.8])

    def motion(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(t, float).reshape(-1)
        s = np.sin(2 * np.pi * freq_hz * t)
        R = np.stack([so3_exp(axis * rot_amp_rad * v) for v in s]) if t.size else np.zeros((0, 3, 3))
        return R, p0 + s[:, None] * amp  # p(t) = p0 + a sin(2π f t)

    return motion


def _sweep_schedule(
    generation: int, stations: list[SimStation], duration_s: float
) -> list[tuple[float, int, int, float]]:
    """(start time, station index in list, axis, rotor frequency) of every sweep in ``[0, duration_s)``."""
    out = []
    if generation == 1:
        slots = int(duration_s * 120)
        for j in range(slots):
            out.append((j / 120.0, (j // 2) % len(stations), j % 2, 60.0))
    else:
        for si, st in enumerate(stations):
            f = TICKS_PER_SECOND / (959000 + 1000 * st.mode)  # rotor frequency (Hz)
            for k in range(int(duration_s * f)):
                for p in (0, 1):
                    out.append((k / f + p / (3 * f), si, p, f))
    return out


def simulate_lighthouse(
    generation: int,
    stations: list[SimStation],
    devices: list[SimDevice],
    duration_s: float,
    rng: np.random.Generator,
    *,
    noise_rad: float = 0.0,
    max_incidence_deg: float = 75.0,
    host_batch_s: float = 0.004,
    timecode_start_s: float = 89.0,
    pose_rate_hz: float = 100.0,
) -> SimRecording:
    """Simulate every sweep hit of ``devices`` by ``stations`` over ``[0, duration_s)``.

    Parameters
    ----------
    generation : 1 (LH1) or 2 (LH2)
    stations, devices : the scene
    duration_s : recording length (s)
    rng : noise source
    noise_rad : angle noise (rad, 1σ, Gaussian)
    max_incidence_deg : a photodiode sees a station when its normal is within this angle of the direction to it
    host_batch_s : host times are the true times rounded to this grid (batched USB reports, ± half a batch)
    timecode_start_s : device clock at true time 0 (s); the 32-bit counter wraps every 2³²/48 MHz ≈ 89.48 s,
        so the default 89 s makes it wrap half a second in
    pose_rate_hz : rate of the ``POSE`` stream (the true poses, host time = true time)

    Returns
    -------
    SimRecording
    """
    cols: dict[str, list] = {k: [] for k in ("time", "device", "station", "axis", "sensor", "angle")}
    cos_max = np.cos(np.deg2rad(max_incidence_deg))
    cams = {(si, a): st.cameras(generation)[a] for si, st in enumerate(stations) for a in (0, 1)}
    for t0, si, axis, freq in _sweep_schedule(generation, stations, duration_s):
        cam = cams[(si, axis)]
        for di, dev in enumerate(devices):
            R, t = dev.motion(np.array([t0]))
            p = dev.points @ R[0].T + t[0]  # p = R x + t
            n_w = dev.normals @ R[0].T
            to_st = cam.position - p
            facing = np.einsum("ij,ij->i", n_w, to_st) / np.linalg.norm(to_st, axis=1) > cos_max
            _, vis = cam.reading_of(p)
            seen = np.flatnonzero(vis & facing)
            if seen.size == 0:
                continue
            ideal = cam.reading_of(p[seen], calibrated=False)[0]
            t_hit = t0 + (ideal + np.pi / 2) / (2 * np.pi * freq)  # time the sweep reaches the angle
            R_h, t_h = dev.motion(t_hit)
            p_h = np.einsum("nab,nb->na", R_h, dev.points[seen]) + t_h  # the photodiode at its hit time
            ang = cam.reading_of(p_h)[0] + rng.normal(0.0, noise_rad, seen.size) * (noise_rad > 0)
            cols["time"].append(t_hit)
            cols["device"].append(np.full(seen.size, di))
            cols["station"].append(np.full(seen.size, stations[si].index))
            cols["axis"].append(np.full(seen.size, axis))
            cols["sensor"].append(seen)
            cols["angle"].append(ang)
    hits = {k: (np.concatenate(v) if v else np.zeros(0)) for k, v in cols.items()}
    for k in ("device", "station", "axis", "sensor"):
        hits[k] = hits[k].astype(np.int64)
    order = np.argsort(hits["time"], kind="stable")
    hits = {k: v[order] for k, v in hits.items()}
    keep = hits["time"] < duration_s
    hits = {k: v[keep] for k, v in hits.items()}
    hits["host"] = np.round(hits["time"] / host_batch_s) * host_batch_s  # batched host stamps
    ticks = np.rint((hits["time"] + timecode_start_s) * TICKS_PER_SECOND).astype(np.int64)
    hits["timecode"] = (ticks % (1 << 32)).astype(np.uint32)  # the 32-bit counter wraps
    poses = {}
    pt = np.arange(0.0, duration_s, 1.0 / pose_rate_hz)
    for dev in devices:
        R, t = dev.motion(pt)
        poses[dev.name] = (pt, np.concatenate([t, rotmat_to_quat(R)], axis=1))
    return SimRecording(generation, list(stations), list(devices), hits, poses)
