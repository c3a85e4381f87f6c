"""Incremental marker tracking: one frame in, the zero-latency and the lagged output out (pure, no I/O).

:class:`MarkerStream` tracks one marker causally with bounded memory; :class:`PointsStream` tracks several markers
of one source frame by frame (``graphmocap live --points``). The offline ``track --points --method fixed-lag``
(:func:`fixed_lag_marker`) runs the very same kernel (:func:`graphmocap.points._stream.step_frame`) over a take,
so live and offline give the same numbers for the same planes.

The lagged output of frame ``k`` is the exact posterior of its state given the frames ``<= k + L`` (``L =
round(lag_s · rate)``); it leaves when frame ``k + L`` is pushed (or at :meth:`MarkerStream.finish`). The
zero-latency output is the posterior given the frames ``<= k``. ``q`` must be a number (``auto`` needs a whole
take: offline estimates it first, live takes it from the settings or an offline result).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graphmocap.points import _kernels as K
from graphmocap.points import _stream as S
from graphmocap.points.config import PointsConfig
from graphmocap.points.planes import MarkerPlanes
from graphmocap.points.result import PointTrack

__all__ = ["MarkerStream", "PointsStream", "StreamRows", "fixed_lag_marker", "lag_frames_of", "STATUS_NAMES"]

#: status codes of the kernel rows → the names of :data:`graphmocap.points.result.POINT_STATUSES`
STATUS_NAMES = ("solved", "predicted", "failed", "failed")


def lag_frames_of(cfg: PointsConfig, rate_hz: float) -> int:
    """``L = round(lag_s · rate)`` frames."""
    return int(round(cfg.lag_s * rate_hz))


def _params(cfg: PointsConfig, q: float, rate_hz: float) -> np.ndarray:
    p = np.zeros(S.PRM_SIZE)
    p[S.P_Q] = float(q)
    p[S.P_POS2] = cfg.prior_position_sigma_m**2
    p[S.P_VEL2] = cfg.prior_velocity_sigma**2
    p[S.P_KIND] = K.KERNEL_IDS[cfg.kernel]
    p[S.P_C] = cfg.kernel_param
    p[S.P_ROBUST] = 0 if cfg.kernel == "none" else int(cfg.update_iterations)
    p[S.P_GATE] = cfg.prior_gate
    p[S.P_GATE_AFTER] = 1.5 / rate_hz  # at least one frame without an accepted plane
    p[S.P_CUT] = 0.0 if cfg.kernel == "none" else cfg.flag_weight  # planes counted as rejected are left out
    p[S.P_FLAG] = cfg.flag_weight
    p[S.P_MIN_PLANES] = cfg.min_planes
    p[S.P_MAX_COND] = cfg.max_cond
    p[S.P_MAX_PRED_S] = cfg.max_predicted_s
    p[S.P_MAX_PRED_STD] = cfg.max_predicted_std_m
    p[S.P_LAG] = lag_frames_of(cfg, rate_hz)
    p[S.P_PERIOD] = 1.0 / rate_hz
    p[S.P_WEIGHTED] = 1.0 if cfg.weighted else 0.0
    p[S.P_K] = cfg.k
    p[S.P_PASSES] = cfg.filter_passes
    p[S.P_FLOOR] = cfg.filter_floor_m
    p[S.P_GAPQ_WIN] = cfg.gap_q_window_s
    p[S.P_GAPQ_H] = max(1, int(round(0.02 * rate_hz)))  # τ ≈ 20 ms
    return p


@dataclass
class StreamRows:
    """Output rows of some frames of one marker (each row: :data:`graphmocap.points._stream.ROW_SIZE` values).

    Attributes
    ----------
    frame : (K,) int; position, std : (K, 3) (m, NaN where failed); status : (K,) str; planes_used,
    planes_rejected : (K,) int; dist_s : (K,) distance to the nearest solved frame the output may use (s)
    """

    frame: np.ndarray
    position: np.ndarray
    std: np.ndarray
    status: np.ndarray
    planes_used: np.ndarray
    planes_rejected: np.ndarray
    dist_s: np.ndarray

    @classmethod
    def of(cls, rows: np.ndarray) -> StreamRows:
        rows = np.asarray(rows, float).reshape(-1, S.ROW_SIZE)
        code = rows[:, 6].astype(np.int64)
        return cls(
            rows[:, 10].astype(np.int64),
            rows[:, 0:3].copy(),
            rows[:, 3:6].copy(),
            np.array(STATUS_NAMES, dtype="<U9")[code],
            rows[:, 7].astype(np.int64),
            rows[:, 8].astype(np.int64),
            rows[:, 9].copy(),
        )


class MarkerStream:
    """Causal fixed-lag tracker of one marker, one frame at a time.

    Parameters
    ----------
    marker : marker ID
    rate_hz : frame rate (the strobe offsets are clamped into one frame period)
    cfg : settings (``q`` is not read: give ``q``)
    q : WNOA PSD (m²/s³), a number
    max_planes_per_frame : most planes one frame can carry for this marker (sizes the node ring)
    """

    def __init__(self, marker: int, rate_hz: float, cfg: PointsConfig, q: float, max_planes_per_frame: int) -> None:
        if not (np.isfinite(q) and q > 0):
            raise ValueError(f"points stream: q must be a positive number, got {q!r}")
        self.marker = int(marker)
        self.cfg = cfg
        self.q = float(q)
        self.prm = _params(cfg, q, rate_hz)
        self.lag_frames = int(self.prm[S.P_LAG])
        self.max_planes = max(1, int(max_planes_per_frame))
        R = (self.lag_frames + 2) * (self.max_planes + 1) + 2
        FR = self.lag_frames + 2
        self.ring = (
            np.zeros(R),
            np.zeros((R, 6)),
            np.zeros((R, 6, 6)),
            np.zeros((R, 6)),
            np.zeros((R, 6, 6)),
            np.zeros((R, 6, 6)),
        )
        self.ist = np.zeros(S.IST_SIZE, np.int64)
        self.ist[S.I_LAST] = -1
        self.ist[S.I_LAST_SOLVED] = -1
        self.fst = np.full(S.FST_SIZE, np.nan)
        self.xl = np.zeros(6)
        self.Pl = np.zeros((6, 6))
        H = 2 * int(self.prm[S.P_GAPQ_H]) + 1
        self.qh_p = np.zeros((H, 4))  # x, y, z, t
        self.qh_ok = np.zeros(H, np.bool_)
        self.frames = (
            np.full(FR, -1, np.int64),
            np.full(FR, -1, np.int64),
            np.zeros(FR, np.bool_),
            np.zeros(FR),
            np.zeros(FR),
            np.zeros(FR, np.int64),
            np.zeros(FR, np.int64),
        )
        self._rt = np.empty(S.ROW_SIZE)
        self._lag = np.empty(S.ROW_SIZE)

    @property
    def n_frames(self) -> int:
        """Frames pushed so far."""
        return int(self.ist[S.I_FRAMES])

    def state(self) -> tuple:
        """All state arrays in the kernel's argument order (after the frame's planes)."""
        return (*self.ring, self.ist, self.fst, self.xl, self.Pl, self.qh_p, self.qh_ok, *self.frames, self.prm)

    def push(
        self, time: float, normal: np.ndarray, offset: np.ndarray, sigma: np.ndarray, dt: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        """Push the next frame (time ``time``, s) with this marker's planes.

        Parameters
        ----------
        normal : (n, 3) unit normals; offset : (n,) ``d`` (m); sigma : (n,) (m, > 0); dt : (n,) measurement time
            after ``time`` (s)

        Returns
        -------
        (zero-latency row of this frame, lagged row of frame ``k − L`` or None, (n,) final robust weights)
        """
        n = int(np.shape(offset)[0])
        if n > self.max_planes:
            raise ValueError(f"points stream: marker {self.marker}: {n} planes in one frame, at most {self.max_planes}")
        w = np.empty(n)
        got = S.step_frame(
            self.n_frames,
            float(time),
            np.ascontiguousarray(normal, float).reshape(n, 3),
            np.ascontiguousarray(offset, float),
            np.ascontiguousarray(sigma, float),
            np.ascontiguousarray(dt, float),
            w,
            *self.state(),
            self._rt,
            self._lag,
        )
        return self._rt.copy(), (self._lag.copy() if got else None), w

    def finish(self) -> np.ndarray:
        """(K, ROW_SIZE) lagged rows of the frames still in the window (given every frame pushed)."""
        F = self.n_frames
        out = []
        for f in range(max(0, F - self.lag_frames), F):
            S.emit_lagged(f, F - 1, *self.ring[1:], *self.frames, self.prm, self._lag)
            out.append(self._lag.copy())
        return np.array(out).reshape(-1, S.ROW_SIZE)


def fixed_lag_marker(
    planes: MarkerPlanes, times: np.ndarray, cfg: PointsConfig, q: float, rate_hz: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every frame of one marker through :class:`MarkerStream` (compiled loop): the offline fixed-lag.

    Parameters
    ----------
    planes : the marker's planes (take order: by frame); times : (F,) frame times (s)
    cfg : settings; q : PSD (m²/s³); rate_hz : frame rate

    Returns
    -------
    lagged rows (F, ROW_SIZE), zero-latency rows (F, ROW_SIZE), (N,) final robust weights (take order)
    """
    T = np.asarray(times, float)
    F = len(T)
    start = np.searchsorted(planes.frame, np.arange(F + 1)).astype(np.int64)
    per_frame = int(np.diff(start).max()) if F else 0
    ms = MarkerStream(planes.marker, rate_hz, cfg, q, per_frame)
    rt = np.empty((F, S.ROW_SIZE))
    lag = np.empty((F, S.ROW_SIZE))
    w = np.empty(len(planes))
    S.run_frames(
        T,
        start,
        np.ascontiguousarray(planes.normal, float),
        np.ascontiguousarray(planes.offset, float),
        np.ascontiguousarray(planes.sigma, float),
        np.ascontiguousarray(planes.time - T[planes.frame], float),
        w,
        *ms.state(),
        rt,
        lag,
    )
    return lag, rt, w


def _reasons(rows: StreamRows, code: np.ndarray, cfg: PointsConfig) -> np.ndarray:
    """Why each frame is not ``solved`` (the smoothers' reasons)."""
    reason = np.full(len(code), "", dtype="<U64")
    seen = rows.planes_used + rows.planes_rejected
    pred = code == S.S_PREDICTED
    reason[pred & (seen == 0)] = "no planes: motion prior"
    reason[pred & (seen > 0) & (rows.planes_used < cfg.min_planes)] = (
        f"fewer than {cfg.min_planes} planes: motion prior"
    )
    reason[pred & (rows.planes_used >= cfg.min_planes)] = "ill-conditioned planes: motion prior"
    reason[code == S.S_FAILED] = (
        f"more than {cfg.max_predicted_s:g} s from a solved frame or std above {cfg.max_predicted_std_m:g} m"
    )
    reason[code == S.S_NOT_STARTED] = "before the marker's first plane"
    return reason


def rows_to_track(marker: int, times: np.ndarray, lag: np.ndarray, rt: np.ndarray, cfg: PointsConfig) -> PointTrack:
    """A :class:`PointTrack` (lagged output, the zero-latency one in ``extra``) from (F, ROW_SIZE) rows."""
    a, b = StreamRows.of(lag), StreamRows.of(rt)
    track = PointTrack(
        marker=int(marker),
        time=np.asarray(times, float).copy(),
        position=a.position,
        status=a.status,
        planes_used=a.planes_used,
        planes_rejected=a.planes_rejected,
        std=a.std,
        reason=_reasons(a, lag[:, 6].astype(np.int64), cfg),
    )
    track.extra = {"realtime_position": b.position, "realtime_std": b.std, "realtime_status": b.status}
    return track


class PointsStream:
    """Several markers of one source, frame by frame (the tracker behind ``graphmocap live --points``).

    Parameters
    ----------
    markers : marker IDs to track
    rate_hz : frame rate
    cfg : settings; q : one PSD for all or per marker ID (m²/s³, numbers)
    max_planes_per_frame : per marker ID (or one bound for all): most planes one frame can carry
    """

    def __init__(
        self,
        markers,
        rate_hz: float,
        cfg: PointsConfig,
        q: float | dict[int, float],
        max_planes_per_frame: int | dict[int, int],
    ) -> None:
        self.markers = [int(m) for m in markers]
        self.cfg = cfg
        qs = q if isinstance(q, dict) else {m: q for m in self.markers}
        mp = (
            max_planes_per_frame
            if isinstance(max_planes_per_frame, dict)
            else {m: max_planes_per_frame for m in self.markers}
        )
        self.streams = {m: MarkerStream(m, rate_hz, cfg, float(qs[m]), int(mp[m])) for m in self.markers}
        self.lag_frames = lag_frames_of(cfg, rate_hz)
        self._ids = np.array(self.markers, np.int64)

    def push(
        self, time: float, marker: np.ndarray, normal: np.ndarray, offset: np.ndarray, sigma: np.ndarray, dt: np.ndarray
    ) -> tuple[dict[int, np.ndarray], dict[int, np.ndarray]]:
        """Push one frame's planes (all markers mixed; IDs not tracked are ignored).

        Returns
        -------
        (zero-latency row per marker, lagged row per marker — empty until ``L`` frames are in)
        """
        marker = np.asarray(marker, np.int64)
        order = np.argsort(marker, kind="stable")
        sm = marker[order]
        rt: dict[int, np.ndarray] = {}
        lag: dict[int, np.ndarray] = {}
        for m in self.markers:
            lo, hi = np.searchsorted(sm, [m, m + 1])
            sel = order[lo:hi]
            r, g, _ = self.streams[m].push(time, normal[sel], offset[sel], sigma[sel], dt[sel])
            rt[m] = r
            if g is not None:
                lag[m] = g
        return rt, lag

    def finish(self) -> dict[int, np.ndarray]:
        """(K, ROW_SIZE) lagged rows per marker of the frames still in the window."""
        return {m: s.finish() for m, s in self.streams.items()}
