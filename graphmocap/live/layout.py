"""Sample layout of a graphmocap LSL source stream (pure numpy; the LSL side is :mod:`graphmocap.live.lsl`).

One LSL sample per frame, channel format double, stamped with the frame's measurement time. Channels:

``frame``
    Channel 0: the source's frame counter (an integer). The tracker's time of frame ``k`` is
    ``start_time + k / rate_hz`` (both in the stream description), exactly as a take's frame times;
    the LSL timestamp is carried to the pose outputs. ``-1`` ends the take (what ``graphmocap replay``
    sends after the last frame; a source that just stops is ended by ``live --end-after``).
slots
    One group per (camera, marker) pair, marker-major (bodies in order, markers in ID order), then
    cameras in rig order. Readings form: one channel ``u`` (px), NaN = not seen. Planes form (a take
    stored as world planes, no rig needed): five channels ``nx, ny, nz, d, sigma``, the plane
    ``n·p = d`` (m) and its distance sigma (m, NaN = unknown), ``d`` NaN = not seen.
time offsets (only when the planes of a frame are measured at different times, e.g. strobed markers)
    ``time_mode`` ``marker``: one channel ``dt`` per marker (s after the frame time, shared by every
    camera); ``slot``: one per slot. ``none``: no such channels, every plane at the frame time.
extra slots
    ``extra_slots`` groups of ``camera, marker, <slot values>, dt`` (NaN when unused) for a second
    reading of one (camera, marker) pair in one frame — a wrong marker ID colliding with the real one.

Decoding returns the frame's readings in slot order, then the extra slots.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from graphmocap.core.model import Rig, RigidBody, Take

__all__ = ["FORMS", "TIME_MODES", "SourceLayout", "DecodedFrame", "layout_for_take", "END_OF_TAKE"]

FORMS = ("readings", "planes")
TIME_MODES = ("none", "marker", "slot")
END_OF_TAKE = -1
_VALUES = {"readings": ("u",), "planes": ("nx", "ny", "nz", "d", "sigma")}
_UNITS = {"u": "pixels", "nx": "normalized", "ny": "normalized", "nz": "normalized", "d": "meters", "sigma": "meters"}
LAYOUT_VERSION = 1


@dataclass
class DecodedFrame:
    """The readings of one sample.

    Attributes
    ----------
    frame : int, the source's frame counter (``END_OF_TAKE`` ends the take)
    camera, marker : (N,) int IDs
    values : (N, V) ``u`` (px) or ``nx, ny, nz, d, sigma``
    dt : (N,) measurement time after the frame time (s)
    problems : dict kind → count of readings dropped as malformed (non-finite outside the NaN
        convention, unknown camera in an extra slot)
    """

    frame: int
    camera: np.ndarray
    marker: np.ndarray
    values: np.ndarray
    dt: np.ndarray
    problems: dict[str, int] = field(default_factory=dict)


_TIME_MODE_CODE = {"none": 0, "marker": 1, "slot": 2}
_NO_SLOT_TIME = np.zeros(0, np.int64)


@njit(cache=True)
def _decode_u(x, cameras, markers, slot_time, mode):
    """:meth:`SourceLayout.decode` of a readings-form sample without extra slots, in one compiled pass.

    A slot is seen when its ``u`` is not NaN; a seen reading whose ``u`` or ``dt`` is not finite is
    dropped and counted. ``mode``: 0 no time channels, 1 one per marker (``slot_time``), 2 one per slot.
    Returns camera, marker, u, dt (in slot order) and the count dropped.
    """
    n = cameras.shape[0]
    t0 = 1 + n
    seen = 0
    for i in range(n):
        if not np.isnan(x[1 + i]):
            seen += 1
    camera = np.empty(seen, np.int64)
    marker = np.empty(seen, np.int64)
    u = np.empty(seen)
    dt = np.empty(seen)
    m = 0
    bad = 0
    for i in range(n):
        v = x[1 + i]
        if np.isnan(v):
            continue
        if mode == 1:
            d = x[t0 + slot_time[i]]
        elif mode == 2:
            d = x[t0 + i]
        else:
            d = 0.0
        if not (np.isfinite(v) and np.isfinite(d)):
            bad += 1
            continue
        camera[m], marker[m], u[m], dt[m] = cameras[i], markers[i], v, d
        m += 1
    return camera[:m], marker[:m], u[:m], dt[:m], bad


@dataclass(frozen=True)
class SourceLayout:
    """Channel layout of a source stream (see the module docstring).

    Attributes
    ----------
    form : ``readings`` or ``planes``
    rate_hz : nominal frame rate
    start_time : time of frame 0 (s)
    cameras, markers : (S,) camera and marker ID of each slot
    time_mode : ``none``, ``marker`` or ``slot``
    time_markers : (T,) marker of each ``dt`` channel (``marker`` mode)
    extra_slots : int
    """

    form: str
    rate_hz: float
    start_time: float
    cameras: np.ndarray
    markers: np.ndarray
    time_mode: str = "none"
    time_markers: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    extra_slots: int = 0

    def __post_init__(self) -> None:
        if self.form not in FORMS:
            raise ValueError(f"stream layout: form must be one of {', '.join(FORMS)}, got {self.form!r}")
        if self.time_mode not in TIME_MODES:
            raise ValueError(f"stream layout: time_mode must be one of {', '.join(TIME_MODES)}, got {self.time_mode!r}")
        object.__setattr__(self, "cameras", np.asarray(self.cameras, np.int64).reshape(-1))
        object.__setattr__(self, "markers", np.asarray(self.markers, np.int64).reshape(-1))
        object.__setattr__(self, "time_markers", np.asarray(self.time_markers, np.int64).reshape(-1))
        if self.cameras.shape != self.markers.shape:
            raise ValueError("stream layout: one camera and one marker per slot")
        if len({(int(c), int(m)) for c, m in zip(self.cameras, self.markers, strict=True)}) != self.n_slots:
            raise ValueError("stream layout: a (camera, marker) pair appears in two slots")
        if not (np.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"stream layout: rate_hz must be positive, got {self.rate_hz}")
        # decoding tables: slot → index of its time channel
        if self.time_mode == "marker":
            pos = {int(m): j for j, m in enumerate(self.time_markers)}
            missing = [int(m) for m in np.unique(self.markers) if int(m) not in pos]
            if missing:
                raise ValueError(f"stream layout: no time channel for marker {missing[0]}")
            object.__setattr__(self, "_slot_time", np.array([pos[int(m)] for m in self.markers], np.int64))

    # ------------------------------------------------------------------ channels
    @property
    def n_slots(self) -> int:
        return int(self.cameras.shape[0])

    @property
    def values_per_slot(self) -> int:
        return len(_VALUES[self.form])

    @property
    def n_time_channels(self) -> int:
        return {"none": 0, "marker": len(self.time_markers), "slot": self.n_slots}[self.time_mode]

    @property
    def extra_width(self) -> int:
        return 3 + self.values_per_slot  # camera, marker, values..., dt

    @property
    def n_channels(self) -> int:
        return 1 + self.n_slots * self.values_per_slot + self.n_time_channels + self.extra_slots * self.extra_width

    def channels(self) -> list[dict[str, str]]:
        """Per channel: ``label``, ``type``, ``unit`` and (where it applies) ``camera``/``marker`` IDs."""
        out = [{"label": "frame", "type": "FrameIndex", "unit": "count"}]
        names = _VALUES[self.form]
        for c, m in zip(self.cameras.tolist(), self.markers.tolist(), strict=True):
            for v in names:
                out.append(
                    {"label": f"c{c}_m{m}_{v}", "type": v, "unit": _UNITS[v], "camera": str(c), "marker": str(m)}
                )
        if self.time_mode == "marker":
            out += [{"label": f"m{m}_dt", "type": "dt", "unit": "seconds", "marker": str(m)} for m in self.time_markers]
        elif self.time_mode == "slot":
            for c, m in zip(self.cameras.tolist(), self.markers.tolist(), strict=True):
                out.append(
                    {"label": f"c{c}_m{m}_dt", "type": "dt", "unit": "seconds", "camera": str(c), "marker": str(m)}
                )
        for j in range(self.extra_slots):
            out.append({"label": f"x{j}_camera", "type": "camera", "unit": "id"})
            out.append({"label": f"x{j}_marker", "type": "marker", "unit": "id"})
            out += [{"label": f"x{j}_{v}", "type": v, "unit": _UNITS[v]} for v in names]
            out.append({"label": f"x{j}_dt", "type": "dt", "unit": "seconds"})
        return out

    def frame_time(self, k: int) -> float:
        """Tracker time of frame ``k`` (s), bit-identical to :attr:`Take.frame_times`."""
        return self.start_time + k / self.rate_hz  # t_k = t_0 + k / rate

    # ------------------------------------------------------------------ encode
    def encode(
        self, frames: np.ndarray, row_frame: np.ndarray, camera: np.ndarray, marker: np.ndarray, values, dt
    ) -> np.ndarray:
        """Samples of ``frames`` (F,) from their readings.

        Parameters
        ----------
        frames : (F,) frame counters of the samples, increasing
        row_frame, camera, marker : (N,) per reading: frame counter, IDs
        values : (N, V) slot values; dt : (N,) time after the frame time (s)

        Returns
        -------
        (F, n_channels) samples. Raises ValueError if a reading has no slot or a frame needs more extra
        slots than the layout has.
        """
        frames = np.asarray(frames, np.int64)
        row_frame = np.asarray(row_frame, np.int64)
        values = np.asarray(values, float).reshape(len(row_frame), self.values_per_slot)
        dt = np.asarray(dt, float).reshape(-1)
        out = np.full((len(frames), self.n_channels), np.nan)
        out[:, 0] = frames
        if not len(row_frame):
            return out
        fi = np.searchsorted(frames, row_frame)
        if np.any(fi >= len(frames)) or np.any(frames[np.minimum(fi, len(frames) - 1)] != row_frame):
            raise ValueError("encode: a reading belongs to none of the frames")
        slot = self._slot_of(camera, marker)
        if np.any(slot < 0):
            i = int(np.flatnonzero(slot < 0)[0])
            raise ValueError(f"encode: camera {int(camera[i])} / marker {int(marker[i])} has no channel")
        key = fi * self.n_slots + slot
        _, first = np.unique(key, return_index=True)
        is_first = np.zeros(len(key), bool)
        is_first[first] = True
        V = self.values_per_slot
        s1 = slot[is_first]
        f1 = fi[is_first]
        for j in range(V):
            out[f1, 1 + s1 * V + j] = values[is_first, j]
        t0 = 1 + self.n_slots * V
        if self.time_mode == "marker":
            out[f1, t0 + self._slot_time[s1]] = dt[is_first]
        elif self.time_mode == "slot":
            out[f1, t0 + s1] = dt[is_first]
        elif np.any(dt != 0):
            raise ValueError("encode: time_mode none but readings measured off the frame time")
        dup = np.flatnonzero(~is_first)
        if dup.size:
            fd = fi[dup]
            # rank of each extra reading within its frame (readings are in frame order)
            start = np.searchsorted(fd, fd, side="left")
            rank = np.arange(dup.size) - start
            if rank.max() >= self.extra_slots:
                raise ValueError(
                    f"encode: a frame needs {rank.max() + 1} extra slots, the layout has {self.extra_slots}"
                )
            base = t0 + self.n_time_channels + rank * self.extra_width
            out[fd, base] = camera[dup]
            out[fd, base + 1] = marker[dup]
            for j in range(V):
                out[fd, base + 2 + j] = values[dup, j]
            out[fd, base + 2 + V] = dt[dup]
        return out

    def _slot_of(self, camera: np.ndarray, marker: np.ndarray) -> np.ndarray:
        """(N,) slot of each (camera, marker) pair, −1 where the layout has none (one table lookup)."""
        camera = np.asarray(camera, np.int64).reshape(-1)
        marker = np.asarray(marker, np.int64).reshape(-1)
        if "_slot_table" not in self.__dict__:
            cams, marks = np.unique(self.cameras), np.unique(self.markers)
            table = np.full((cams.size, marks.size), -1, np.int64)  # dense: the slots are (nearly) a full grid
            table[np.searchsorted(cams, self.cameras), np.searchsorted(marks, self.markers)] = np.arange(self.n_slots)
            object.__setattr__(self, "_slot_table", (cams, marks, table))
        cams, marks, table = self.__dict__["_slot_table"]
        if not (cams.size and marks.size):
            return np.full(camera.shape, -1, np.int64)
        ci = np.clip(np.searchsorted(cams, camera), 0, cams.size - 1)
        mi = np.clip(np.searchsorted(marks, marker), 0, marks.size - 1)
        hit = (cams[ci] == camera) & (marks[mi] == marker)
        return np.where(hit, table[ci, mi], -1)

    # ------------------------------------------------------------------ decode
    def decode(self, sample: np.ndarray, known_cameras: np.ndarray | None = None) -> DecodedFrame:
        """The readings of one sample (see :class:`DecodedFrame`); never raises on bad values.

        ``frame`` is ``None``-like (``-2``) when the frame channel is not a non-negative integer or -1.
        """
        x = np.asarray(sample, float).reshape(-1)
        V = self.values_per_slot
        f = float(x[0])
        frame = int(f) if math.isfinite(f) and f == math.floor(f) and -1 <= f < 2**53 else -2
        problems: dict[str, int] = {}
        if V == 1 and not self.extra_slots and x.shape[0] == self.n_channels:
            # the readings form without extra slots (the usual source): one compiled pass, same result
            mode = _TIME_MODE_CODE[self.time_mode]
            slot_time = self.__dict__.get("_slot_time", _NO_SLOT_TIME)
            camera, marker, u, dt, bad = _decode_u(x, self.cameras, self.markers, slot_time, mode)
            if bad:
                problems["non-finite reading"] = int(bad)
            return DecodedFrame(frame, camera, marker, u.reshape(-1, 1), dt, problems)
        return self._decode_numpy(x, frame, known_cameras)

    def _decode_numpy(self, x: np.ndarray, frame: int, known_cameras: np.ndarray | None = None) -> DecodedFrame:
        """:meth:`decode`, every layout (the compiled pass covers the readings form without extra slots)."""
        V = self.values_per_slot
        problems: dict[str, int] = {}
        vals = x[1 : 1 + self.n_slots * V].reshape(self.n_slots, V)
        t0 = 1 + self.n_slots * V
        key = 0 if V == 1 else 3  # the ``u`` or ``d`` channel tells whether the slot saw its marker
        seen = ~np.isnan(vals[:, key])
        idx = np.flatnonzero(seen)
        camera, marker, values = self.cameras[idx], self.markers[idx], vals[idx]
        if self.time_mode == "marker":
            dt = x[t0 + self._slot_time[idx]]
        elif self.time_mode == "slot":
            dt = x[t0 + idx]
        else:
            dt = np.zeros(idx.size)
        if self.extra_slots:
            ex = x[t0 + self.n_time_channels :].reshape(self.extra_slots, self.extra_width)
            used = ~np.isnan(ex[:, 2 + key])
            ex = ex[used]
            ok_ids = np.isfinite(ex[:, :2]).all(axis=1) & (ex[:, :2] == np.floor(ex[:, :2])).all(axis=1)
            if known_cameras is not None:
                ok_ids &= np.isin(np.where(ok_ids, ex[:, 0], -1), known_cameras)
            if (~ok_ids).any():
                problems["unknown camera or marker in an extra slot"] = int((~ok_ids).sum())
            ex = ex[ok_ids]
            camera = np.concatenate([camera, ex[:, 0].astype(np.int64)])
            marker = np.concatenate([marker, ex[:, 1].astype(np.int64)])
            values = np.concatenate([values, ex[:, 2 : 2 + V]])
            dt = np.concatenate([dt, ex[:, 2 + V] if self.time_mode != "none" else np.zeros(len(ex))])
        # NaN means "not seen" only in the key channel: any other non-finite value is malformed
        finite = np.isfinite(values).all(axis=1) if V == 1 else np.isfinite(values[:, :4]).all(axis=1)
        if V > 1:
            finite &= ~np.isinf(values[:, 4])
        finite &= np.isfinite(dt)
        if (~finite).any():
            problems["non-finite reading"] = int((~finite).sum())
            camera, marker, values, dt = camera[finite], marker[finite], values[finite], dt[finite]
        return DecodedFrame(frame, camera, marker, values, dt, problems)

    # ------------------------------------------------------------------ description
    def to_dict(self) -> dict[str, str]:
        """Scalar settings for the stream description (``repr``-exact numbers)."""
        return {
            "layout_version": str(LAYOUT_VERSION),
            "form": self.form,
            "rate_hz": repr(float(self.rate_hz)),
            "start_time": repr(float(self.start_time)),
            "time_mode": self.time_mode,
            "extra_slots": str(int(self.extra_slots)),
        }

    @classmethod
    def from_description(cls, settings: dict[str, str], channels: list[dict[str, str]]) -> SourceLayout:
        """Rebuild a layout from :meth:`to_dict` and :meth:`channels`; ValueError names the first mismatch."""
        try:
            version = int(settings.get("layout_version", ""))
            form = settings["form"]
            rate = float(settings["rate_hz"])
            start = float(settings["start_time"])
            mode = settings["time_mode"]
            extra = int(settings["extra_slots"])
        except (KeyError, ValueError) as exc:
            raise ValueError(f"stream description: missing or bad graphmocap setting ({exc})") from None
        if version != LAYOUT_VERSION:
            raise ValueError(f"stream description: layout version {version}, this graphmocap reads {LAYOUT_VERSION}")
        if form not in FORMS:
            raise ValueError(f"stream description: unknown form {form!r}")
        key = _VALUES[form][0 if form == "readings" else 3]
        slots = [ch for ch in channels if ch.get("type") == key and "camera" in ch]
        try:
            cams = [int(ch["camera"]) for ch in slots]
            marks = [int(ch["marker"]) for ch in slots]
            tmarks = [
                int(ch["marker"]) for ch in channels if ch.get("type") == "dt" and "camera" not in ch and "marker" in ch
            ]
        except (KeyError, ValueError):
            raise ValueError("stream description: a channel's camera/marker ID is not an integer") from None
        layout = cls(
            form, rate, start, np.array(cams, np.int64), np.array(marks, np.int64), mode, np.array(tmarks), extra
        )
        want = layout.channels()
        if len(want) != len(channels):
            raise ValueError(f"stream description: {len(channels)} channels described, the layout needs {len(want)}")
        for j, (w, g) in enumerate(zip(want, channels, strict=True)):
            if w["label"] != g.get("label"):
                raise ValueError(f"stream description: channel {j} is {g.get('label')!r}, expected {w['label']!r}")
        return layout


def layout_for_take(take: Take, readings: np.ndarray | None) -> SourceLayout:
    """The smallest layout that carries ``take`` exactly (readings form when ``readings`` are given)."""
    obs = take.observations
    form = "readings" if readings is not None else "planes"
    if form == "readings" and take.rig is None:
        raise ValueError("a raw-readings take needs its rig")
    # a take without bodies (single markers, `live --points`) carries every marker of its planes
    marker_ids = np.concatenate([b.marker_ids for b in take.bodies]) if take.bodies else np.unique(obs.marker)
    cam_ids = take.rig.ids if take.rig is not None else np.unique(obs.camera)
    cams = np.tile(cam_ids, len(marker_ids))
    marks = np.repeat(marker_ids, len(cam_ids))
    dt = obs.time - take.frame_times[obs.frame] if len(obs) else np.zeros(0)
    mode, tmarks = "none", np.zeros(0, np.int64)
    if np.any(dt != 0):
        # one time per (frame, marker) across cameras: per-marker channels suffice
        order = np.lexsort((obs.marker, obs.frame))
        same = (np.diff(obs.frame[order]) == 0) & (np.diff(obs.marker[order]) == 0)
        consistent = np.all(np.diff(dt[order])[same] == 0)
        mode, tmarks = ("marker", marker_ids) if consistent else ("slot", np.zeros(0, np.int64))
    layout = SourceLayout(form, float(take.rate_hz), float(take.start_time), cams, marks, mode, tmarks, 0)
    if len(obs):
        slot = layout._slot_of(obs.camera, obs.marker)
        key = obs.frame * max(layout.n_slots, 1) + slot
        uniq = np.unique(key)
        # extra readings of a frame = its readings − its distinct (camera, marker) pairs
        per_frame = np.bincount(obs.frame, minlength=take.n_frames) - np.bincount(
            uniq // max(layout.n_slots, 1), minlength=take.n_frames
        )
        extra = int(per_frame.max())
        if extra:
            layout = SourceLayout(form, layout.rate_hz, layout.start_time, cams, marks, mode, tmarks, extra)
    return layout


def take_samples(
    take: Take, readings: np.ndarray | None, layout: SourceLayout, start: int, stop: int, frame_offset: int = 0
) -> np.ndarray:
    """(stop − start, n_channels) samples of frames ``[start, stop)`` of ``take``, counters ``+ frame_offset``."""
    obs = take.observations
    a, b = np.searchsorted(obs.frame, [start, stop], side="left")
    rows = slice(a, b)
    frames = np.arange(start, stop)
    if layout.form == "readings":
        values = np.asarray(readings)[rows].reshape(-1, 1)
    else:
        sig = obs.sigma[rows]
        values = np.column_stack([obs.normal[rows], obs.offset[rows], sig])
    dt = obs.time[rows] - take.frame_times[obs.frame[rows]]  # measured this long after the frame time
    samples = layout.encode(frames, obs.frame[rows], obs.camera[rows], obs.marker[rows], values, dt)
    samples[:, 0] += frame_offset
    return samples


def check_against(layout: SourceLayout, bodies: tuple[RigidBody, ...], rig: Rig | None) -> None:
    """ValueError (one line) when ``bodies``/``rig`` do not fit the stream's channels."""
    stream_markers = set(layout.markers.tolist())
    for b in bodies:
        missing = [int(m) for m in b.marker_ids if int(m) not in stream_markers]
        if len(missing) == b.n_markers:
            raise ValueError(
                f"bodies: no marker of body {b.name!r} ({', '.join(map(str, b.marker_ids.tolist()))}) "
                f"is in the stream (its markers: {_short(sorted(stream_markers))})"
            )
        if missing:
            raise ValueError(f"bodies: marker {missing[0]} of body {b.name!r} is not in the stream")
    if layout.form == "readings":
        if rig is None:
            raise ValueError("the stream sends raw readings: give --rig RIG.yaml (the stream carries none)")
        unknown = sorted(set(layout.cameras.tolist()) - set(rig.ids.tolist()))
        if unknown:
            raise ValueError(
                f"rig: camera {unknown[0]} of the stream is not in the rig (rig cameras: {_short(rig.ids)})"
            )


def _short(ids) -> str:
    ids = [int(i) for i in ids]
    return ", ".join(map(str, ids[:12])) + (", ..." if len(ids) > 12 else "")
