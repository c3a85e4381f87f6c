"""A fixed-lag track: :class:`FixedLagRecorder` (one body's tracker plus its output rows) and
:func:`track_fixed_lag` (every body of a take through it).

``graphmocap track --method fixed-lag`` and ``graphmocap live`` both push frames through
:class:`FixedLagRecorder`, so that live and offline give the same numbers.
"""

from __future__ import annotations

import time as _time

import gtsam
import numpy as np

from graphmocap.core.model import Take
from graphmocap.core.result import BodyTrack, TrackResult
from graphmocap.engine.config import SmootherConfig
from graphmocap.engine.fixed_lag.tracker import FixedLagEstimate, FixedLagTracker
from graphmocap.engine.frames import BodyFrames, FramePlanes
from graphmocap.engine.graph import pose_into, record_frame, std_into
from graphmocap.engine.init import init_pass
from graphmocap.engine.noise import rescaled
from graphmocap.engine.qestimate import resolve_q

__all__ = ["FixedLagRecorder", "track_fixed_lag", "fixed_lag_info"]


class FixedLagRecorder:
    """One body's :class:`FixedLagTracker` plus the per-frame bookkeeping of its output track.

    Both :func:`track_fixed_lag` (a whole take) and ``graphmocap live`` (one frame at a time, as
    samples arrive) push frames through this class, so that live and offline give the same numbers.

    Parameters
    ----------
    body : str, body name
    config : SmootherConfig with numeric ``q_rotation``/``q_translation``
    rate_hz : float, nominal frame rate
    capacity : int, rows allocated up front (grows as needed)

    Notes
    -----
    Frames are pushed in order, one per frame index ``0, 1, 2, ...`` (a frame without planes is an
    empty :class:`FramePlanes`). A frame's row is *final* once it left the window: it then holds the
    smoothed pose (or, when the window was dropped by a reset or the smoothed pose was already
    marginalised, the zero-latency pose) and the plane diagnostics of that pose. :meth:`pop_final`
    hands out the final rows and forgets them (a long live session keeps only the window in memory);
    :meth:`finish` flushes the window and returns the rows not popped yet.
    """

    def __init__(self, body: str, config: SmootherConfig, rate_hz: float, capacity: int = 1024) -> None:
        self.body = body
        self.cfg = config
        self.tracker = FixedLagTracker(config, rate_hz)
        self.first_frame = 0  # frame index of row 0 of the buffers
        self.n_pushed = 0  # frames pushed so far (= the next frame index)
        self.n_final = 0  # frames [0, n_final) are final
        self._buf = self._alloc(max(1, int(capacity)))
        # per frame with a zero-latency pose and no final row yet: (planes, pose, twist or None)
        self._open: dict[int, tuple[FramePlanes, gtsam.Pose3, np.ndarray | None]] = {}

    def _alloc(self, n: int) -> BodyTrack:
        track = BodyTrack.empty(self.body, np.full(n, np.nan))
        track.std = np.full((n, 6), np.nan)
        track.extra["realtime_position"] = np.full((n, 3), np.nan)
        track.extra["realtime_quat"] = np.full((n, 4), np.nan)
        track.extra["realtime_std"] = np.full((n, 6), np.nan)
        track.extra["reset"] = np.zeros(n, bool)
        track.extra["latency_s"] = np.zeros(n)
        return track

    def _grow(self, need: int) -> None:
        old = self._buf
        if need <= old.n_frames:
            return
        new = self._alloc(max(need, 2 * old.n_frames))
        _copy_rows(old, new, 0, old.n_frames, 0)
        new.flagged = old.flagged
        self._buf = new

    def push(self, fp: FramePlanes) -> FixedLagEstimate:
        """Track frame ``fp`` (its index must be :attr:`n_pushed`) and record its outputs."""
        k = fp.frame
        if k != self.n_pushed:
            raise ValueError(f"FixedLagRecorder({self.body!r}): expected frame {self.n_pushed}, got {k}")
        i = k - self.first_frame
        self._grow(i + 1)
        buf = self._buf
        t0 = _time.perf_counter()
        est = self.tracker.push(fp)
        buf.extra["latency_s"][i] = _time.perf_counter() - t0
        buf.time[i] = fp.time
        buf.status[i] = est.status
        buf.iterations[i] = est.iterations
        buf.extra["reset"][i] = est.reset
        if est.pose is not None:
            extra = buf.extra
            pose_into(est.pose, extra["realtime_position"], extra["realtime_quat"], i)
            std_into(est.covariance, extra["realtime_std"], i)
            self._open[k] = (fp, est.pose, est.velocity)
        if est.lagged_frame is not None and est.lagged_frame in self._open:
            kl = est.lagged_frame
            # a strobed frame's planes are judged where the graph put them: composed onto the frame time
            # (engine/timed.py), else on the interpolation to the next state
            fc = self.tracker.composed_frame(kl, self._open[kl][0])
            if fc is not None:
                fp, pose_rt, twist = self._open[kl]
                self._open[kl] = (fc, pose_rt, twist)
                self._record(kl, est.lagged_pose, est.lagged_covariance)
            else:
                u = self.tracker.strobed_residuals(kl, self._open[kl][0])
                self._record(kl, est.lagged_pose, est.lagged_covariance, u)
        self.n_pushed = k + 1
        # the frame leaving the window now is lag_frames older than this one: older frames are done
        self._close_upto(self.n_pushed - self.tracker.lag_frames)
        return est

    def _record(
        self,
        k: int,
        pose: gtsam.Pose3,
        cov: np.ndarray | None,
        strobed_u: np.ndarray | None = None,
        std: np.ndarray | None = None,
    ) -> None:
        """Frame ``k``'s final row: ``pose``, its plane diagnostics, and the std of ``cov`` (or ``std``, (6,), as is)."""
        fp, _, twist = self._open.pop(k)
        tw = twist if twist is not None and np.isfinite(twist).all() else None
        i = k - self.first_frame
        record_frame(self._buf, i, pose, fp, self.cfg, tw, strobed_u)
        if std is not None:
            self._buf.std[i] = std
        else:
            std_into(cov, self._buf.std, i)

    def _close_upto(self, stop: int) -> None:
        """Frames below ``stop`` that never got a smoothed pose keep their zero-latency one."""
        for k in range(self.n_final, max(self.n_final, stop)):
            if k in self._open:
                self._record(k, self._open[k][1], None, std=self._buf.extra["realtime_std"][k - self.first_frame])
        self.n_final = max(self.n_final, stop)

    def pop_final(self) -> BodyTrack:
        """The final rows not handed out yet, frames ``[first_frame, n_final)`` (``first_frame`` advances).

        ``flagged`` entries are numbered within the returned rows (row 0 = the old ``first_frame``).
        """
        m = self.n_final - self.first_frame
        buf = self._buf
        out = self._alloc(m)
        _copy_rows(buf, out, 0, m, 0)
        out.flagged = [f for f in buf.flagged if f[0] < m]
        if m:
            rest = self.n_pushed - self.n_final  # rows still open
            _copy_rows(buf, buf, m, m + rest, 0)  # shift the open rows to the front (numpy copes with the overlap)
            _clear_rows(buf, rest, rest + m)
            buf.flagged = [(f - m, c, mk) for f, c, mk in buf.flagged if f >= m]
        self.first_frame = self.n_final
        return self._finish_rows(out)

    def _finish_rows(self, track: BodyTrack) -> BodyTrack:
        if not self.cfg.covariance:
            track.std = None
        return track

    def finish(self, final_updates: int = 0) -> BodyTrack:
        """Flush the window (``final_updates``: see :meth:`FixedLagTracker.flush`); the rows not popped yet."""
        for kl, pose, cov in self.tracker.flush(final_updates):
            if kl in self._open:
                self._record(kl, pose, cov)
        self._close_upto(self.n_pushed)
        return self.pop_final()


def _copy_rows(src: BodyTrack, dst: BodyTrack, a: int, b: int, at: int) -> None:
    """Rows ``[a, b)`` of ``src`` into ``dst`` from row ``at`` (every per-frame array, not ``flagged``)."""
    n = b - a
    for name in (
        "time",
        "position",
        "quat",
        "status",
        "planes_used",
        "planes_rejected",
        "residual_rms_m",
        "iterations",
    ):
        getattr(dst, name)[at : at + n] = getattr(src, name)[a:b]
    dst.std[at : at + n] = src.std[a:b]
    for name, arr in src.extra.items():
        dst.extra[name][at : at + n] = arr[a:b]


def _clear_rows(t: BodyTrack, a: int, b: int) -> None:
    """Rows ``[a, b)`` back to an unused frame (``failed``, no pose)."""
    for arr in (t.time, t.position, t.quat, t.residual_rms_m, t.std):
        arr[a:b] = np.nan
    t.status[a:b] = "failed"
    for arr in (t.planes_used, t.planes_rejected, t.iterations):
        arr[a:b] = 0
    for name, arr in t.extra.items():
        arr[a:b] = False if arr.dtype == bool else (0.0 if name == "latency_s" else np.nan)


def track_fixed_lag(
    take: Take, config: SmootherConfig | None = None, progress=None, final_updates: int = 0
) -> TrackResult:
    """Run one :class:`FixedLagRecorder` per body over a whole take.

    ``final_updates``: extra iSAM2 iterations at the end of the take (see :meth:`FixedLagTracker.flush`).

    Returns
    -------
    TrackResult with method ``fixed-lag``: ``position``/``quat`` hold the smoothed pose of each frame
    as it left the window, ``extra['realtime_position']``/``extra['realtime_quat']`` the zero-latency
    output, ``extra['latency_s']`` the per-frame update time (s).
    """
    cfg = config or SmootherConfig()
    t_start = _time.perf_counter()
    tracks: dict[str, BodyTrack] = {}
    resets = {}
    q_used: dict[str, list[float]] = {}
    sigma_scale: dict[str, float] = {}
    for body in take.bodies:
        frames = BodyFrames(take, body, cfg.default_plane_sigma_m)
        cfg_b = cfg
        if cfg.q_is_auto or cfg.plane_sigma_scale == "auto":
            ip = init_pass(frames, cfg)
            cfg_b = resolve_q(cfg, take.frame_times, ip.poses(), ip.ok)
            frames, _, sigma_scale[body.name] = rescaled(frames, cfg, ip)  # the noise the data show
        else:
            sigma_scale[body.name] = float(cfg.plane_sigma_scale)
            frames = frames.with_sigma_scale(sigma_scale[body.name]) if sigma_scale[body.name] != 1.0 else frames
        q_used[body.name] = [cfg_b.q_rotation, cfg_b.q_translation]
        recorder = FixedLagRecorder(body.name, cfg_b, take.rate_hz, capacity=take.n_frames)
        for k in range(take.n_frames):
            recorder.push(frames[k])
            if progress is not None:
                progress(1)
        tracks[body.name] = recorder.finish(final_updates)
        resets[body.name] = int(recorder.tracker.resets)
    info = fixed_lag_info(cfg, [t.extra["latency_s"] for t in tracks.values()], resets, q_used)
    info["plane_sigma_scale"] = sigma_scale
    return TrackResult("fixed-lag", tracks, seconds=_time.perf_counter() - t_start, info=info)


def fixed_lag_info(cfg: SmootherConfig, latencies: list[np.ndarray], resets: dict, q_used: dict) -> dict:
    """``TrackResult.info`` of a fixed-lag run: lag, update-time percentiles (ms), resets and q per body."""
    lat = np.concatenate(latencies) if latencies else np.zeros(0)
    return {
        "lag_s": cfg.lag_s,
        "latency_ms_p50": float(np.percentile(lat, 50) * 1e3) if lat.size else float("nan"),
        "latency_ms_p99": float(np.percentile(lat, 99) * 1e3) if lat.size else float("nan"),
        "latency_ms_mean": float(lat.mean() * 1e3) if lat.size else float("nan"),
        "resets": resets,
        "q": q_used,
        "config": cfg.to_dict(),
    }
