"""Real-time tracking with a sliding-window factor graph.

The window is, by default (``chain_window: true``), :class:`~graphmocap.engine.fixed_lag.window.ChainWindow`:
``gtsam.ISAM2`` driven as a time-ordered chain, with the lagged covariance from its information-form mirror
(:mod:`graphmocap.engine.fixed_lag.information`) when ``covariance`` is set; ``chain_window: false`` uses
``gtsam.IncrementalFixedLagSmoother`` (the reference).

Per frame: predict from the motion prior, refine the prediction with the per-frame Newton solve when
the frame is well determined, insert the frame's factor (by default one compressed factor for a
well-determined frame, :mod:`graphmocap.engine.compress`; else the stacked point-on-plane factor) and the
WNOA motion factor, update. Frames with fewer than ``min_planes`` planes (or none) are carried by the
motion prior.
"""

from __future__ import annotations

import time as _time
from collections import deque
from dataclasses import dataclass, replace

import gtsam
import numpy as np

from graphmocap.engine.compress import compress_from, fast_start, frame_start_for
from graphmocap.engine.config import SmootherConfig
from graphmocap.engine.fixed_lag.window import ChainWindow
from graphmocap.engine.frames import FramePlanes
from graphmocap.engine.gaps import GapExtrapolator
from graphmocap.engine.graph import (
    CONFLICT_DELTA_CHI2,
    CONFLICT_Q_FACTOR,
    CONFLICT_ROUNDS,
    REACQUIRE_FRAMES,
    V,
    X,
    first_state_priors,
    frame_covariance,
    interpolated_plane_factor,
    motion_factor,
    plane_factor,
    predict,
    prior_conflict,
    reacquired_plane_factors,
    strobe_compensated,
    strobe_split,
    strobed_whitened_residuals,
)
from graphmocap.engine.init import FrameInit, better_start, is_jump, newton_init
from graphmocap.engine.timed import compensated_frame, compressed_timing, timed_factor
from graphmocap.factors import plane_residuals

__all__ = ["FixedLagEstimate", "FixedLagTracker"]

#: Information of a composed timed frame's Gaussian (:func:`graphmocap.engine.timed.timed_factor`): the IRLS
#: weights (True: the linearisation of GTSAM's robust factors in the exact path, and the batch's timed Gaussians)
#: or the curvature ``ρ″`` (False, round 3: the planes weigh less against the motion prior; measured side by side
#: with ``benchmarks/bench_timed.py causes``, docs/timed-planes.md).
TIMED_IRLS = True


@dataclass
class FixedLagEstimate:
    """What :meth:`FixedLagTracker.push` returns for one frame.

    Attributes
    ----------
    frame : int, the frame just pushed
    status : str, ``solved``, ``predicted`` or ``failed`` (not yet started)
    pose : gtsam.Pose3 or None, filtered newest pose (zero latency)
    covariance : (6, 6) or None, its marginal covariance (tangent order ``[ω, v]``, body frame)
    velocity : (6,) or None, filtered body twist ``[ω, v]`` (rad/s, m/s)
    lagged_frame : int or None, the frame leaving the window now (smoothed at the lag)
    lagged_pose : gtsam.Pose3 or None
    lagged_covariance : (6, 6) or None
    reset : bool, the smoother was reset at this frame
    iterations : int, Newton iterations of the initialisation
    """

    frame: int
    status: str
    pose: gtsam.Pose3 | None = None
    covariance: np.ndarray | None = None
    velocity: np.ndarray | None = None
    lagged_frame: int | None = None
    lagged_pose: gtsam.Pose3 | None = None
    lagged_covariance: np.ndarray | None = None
    reset: bool = False
    iterations: int = 0


class FixedLagTracker:
    """Sliding-window smoother for one rigid body, fed one frame at a time.

    Parameters
    ----------
    config : SmootherConfig
    rate_hz : float
        Nominal frame rate; fixes how many frames the lag spans.

    Notes
    -----
    ``push(frame)`` returns the filtered newest pose and the smoothed pose of the frame that is
    about to leave the window (``lag_frames`` frames older). :meth:`flush` returns the final
    estimates of the frames still in the window at the end of a take.
    """

    def __init__(self, config: SmootherConfig | None = None, rate_hz: float = 300.0) -> None:
        self.cfg = config or SmootherConfig(q_rotation=0.5, q_translation=0.05)
        if self.cfg.q_is_auto:
            raise ValueError(
                "FixedLagTracker needs numeric q_rotation/q_translation ('auto' estimates them from a whole "
                "take: use track_fixed_lag, or estimate them on a calibration take)"
            )
        self.rate_hz = float(rate_hz)
        # frames whose timestamp is at least lag old are marginalised by GTSAM; keep one frame of margin
        self.lag_frames = max(1, int(np.floor(self.cfg.lag_s * self.rate_hz + 1e-9)))
        self._new_smoother()
        self.started = False
        self.k_last: int | None = None
        self.t_last = 0.0
        self.pose_last: gtsam.Pose3 | None = None
        self.vel_last = np.zeros(6)
        self._window: deque[tuple[int, float]] = deque()  # (frame, time) of the frames in the window
        self._pending: tuple[FramePlanes, gtsam.Pose3, int] | None = None  # first fix, held one frame
        self._last_in: tuple[int, float] | None = None
        self._carry: FramePlanes | None = None  # strobed planes measured after the newest state
        self._t_last_fix = -np.inf  # time of the last frame fixed by its own planes
        self._t_last_unfixed = -np.inf  # time of the last frame its own planes did not fix (a gap)
        # zero-latency output of frames without planes: constant acceleration from the latest fixes
        self._gap_output = GapExtrapolator()
        # the frames in the window without planes -> their zero-latency (extrapolated) pose, and the two
        # newest frames with planes: a frame that fewer than two later frames' planes have reached leaves
        # with that pose (_leaving_pose)
        self._gap_poses: dict[int, gtsam.Pose3] = {}
        self._k_prev_measured = self._k_last_measured = -1
        self.resets = 0
        # buffers of the compiled per-frame start (None: compression off, the general path only)
        self._fs = frame_start_for(self.cfg)
        self._q_psd = self.cfg.q_psd  # (the motion factors' PSD, built once)
        # timed planes composed onto the frame time (engine/timed.py): frame -> its moved planes, for diagnostics
        self._timed = compressed_timing(self.cfg)
        self._timed_frames: dict[int, FramePlanes] = {}
        #: seconds spent so far in the per-frame start (Newton), building factors, the GTSAM update
        #: (with the estimates) and the lagged covariance (benchmarks' time split; ordinary frames only);
        #: ``last_split``: the same for the last frame pushed
        self._split_total = [0.0, 0.0, 0.0, 0.0]
        self._split_last = [0.0, 0.0, 0.0, 0.0]  # (Python floats: numpy scalar writes cost µs per frame)

    @property
    def split(self) -> np.ndarray:
        """(4,) seconds spent so far in the start, building factors, the update, the lagged covariance."""
        return np.array(self._split_total)

    @property
    def last_split(self) -> np.ndarray:
        """(4,) the same for the last frame pushed."""
        return np.array(self._split_last)

    def _new_smoother(self) -> None:
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(self.cfg.relinearize_threshold)
        params.relinearizeSkip = int(self.cfg.relinearize_skip)
        # without this, removed (marginalised) factor slots pile up and updates slow down over hours
        params.findUnusedFactorSlots = True
        # the window is (lag + a margin); GTSAM marginalises keys older than this. It must hold the
        # lag_frames frames even when lag_s is shorter than one frame interval (lag_frames >= 1)
        lag = max(self.cfg.lag_s, self.lag_frames / self.rate_hz)
        if self.cfg.chain_window:
            # per-variable thresholds (poses, velocities; SmootherConfig.relinearize_threshold_velocity says
            # why the velocities' is looser). A velocity moves by acceleration × Δt each frame
            thresholds = gtsam.ISAM2ThresholdMap()
            thresholds.insert(("x", np.full(6, self.cfg.relinearize_threshold)))
            thresholds.insert(("v", np.full(6, self.cfg.relinearize_threshold_velocity)))
            params.setRelinearizeThreshold(thresholds)
            # full back-substitution every update (wildfire threshold 0): nothing re-eliminates the old
            # states of the chain, so with GTSAM's default 1e-3 their δ went stale by up to 1e-3 (rad, m)
            # and the lagged output with it (measured on noise_free: 0.0011° rotation RMSE, 0.00026° now)
            params.setOptimizationParams(gtsam.ISAM2GaussNewtonParams(0.0))
            self.smoother = ChainWindow(
                lag + 0.5 / self.rate_hz,
                params,
                track_information=self.cfg.covariance,  # the lagged covariance without ISAM2's marginal
                states_hint=self.lag_frames + 4,  # (the window holds lag_frames + 1 states, + margin)
            )
        else:
            self.smoother = gtsam.IncrementalFixedLagSmoother(lag + 0.5 / self.rate_hz, params)

    # ------------------------------------------------------------------ per frame
    def push(self, fp: FramePlanes) -> FixedLagEstimate:
        """Insert one frame and update; never raises on a GTSAM failure (the frame is marked ``reset``)."""
        k, t = fp.frame, fp.time
        xk, vk = X(k), V(k)
        t_in = _time.perf_counter()  # time split (self.split): start, factors, update, covariance
        last = self._split_last = [0.0, 0.0, 0.0, 0.0]
        if self._last_in is not None and (k <= self._last_in[0] or t <= self._last_in[1]):
            raise ValueError(f"frames must arrive in order: got frame {k} at {t} s after frame {self._last_in[0]}")
        self._last_in = (k, t)
        composed = self._timed and self.started and fp.strobed
        fp_timed = fp  # (the planes with their own times)
        if composed:
            # timed planes moved to the frame time along the filter's twist (the motion prior's prediction):
            # from here on an ordinary frame, compressed into one prior (engine/timed.py)
            fp = self._compose(fp)
        if self.started:
            pred = predict(self.pose_last, self.vel_last, t - self.t_last)
        else:
            pred = self._pending[1] if self._pending is not None else None
        # compiled start of an ordinary frame (one numba call; None: the general path below decides —
        # always for strobed frames, whose start moves each strobed marker to the frame time first)
        fast = fast_start(xk, self._fs, fp, pred, self.cfg) if self.started else None
        fp_init = fp
        if fast is not None:
            init = FrameInit(True, fast.pose, fast.iterations, np.zeros(fp.n, bool))
        else:
            if self.started and self.cfg.strobe_interpolation:
                fp_init = strobe_compensated(fp, self.vel_last)  # strobed planes moved to the frame time
            init = newton_init(fp_init, pred, self.cfg)
        if not self.started:
            if self._pending is None:
                if not init.ok:
                    return FixedLagEstimate(k, "failed", iterations=init.iterations)
                # hold the first fix one frame: the next one gives its velocity, so the (weak)
                # velocity prior does not pull a body that is already moving towards rest
                self._pending = (fp, init.pose, init.iterations)
                cov = frame_covariance(init.pose, fp) if self.cfg.realtime_covariance else None
                return FixedLagEstimate(k, "solved", pose=init.pose, covariance=cov, iterations=init.iterations)
            fp0, pose_first, it0 = self._pending
            self._pending = None
            v0 = np.zeros(6)
            if init.ok:
                v0 = gtsam.Pose3.Logmap(pose_first.between(init.pose)) / (t - fp0.time)  # ξ ≈ Log(T0⁻¹T1)/Δt
            self._start(fp0, pose_first, it0, v0, solved=True)
            if not self.started:
                return FixedLagEstimate(k, "failed", iterations=init.iterations)
            pred = predict(self.pose_last, self.vel_last, t - self.t_last)
            if self._timed and fp.strobed and int(strobe_split(fp)[0].sum()) < self.cfg.min_planes:
                composed = True  # (all-timed: its planes along the start's twist, as every later frame's; see _start)
                fp = self._compose(fp)

        if fast is None:
            init = better_start(pred, init, fp_init)  # (the compiled start applied this test itself)
        # a jump is only told apart from drift when the previous frame was fixed: after a gap the
        # prediction is expected to be off, and the Newton start plus the graph absorb that
        recent_fix = t - self._t_last_fix <= 2.5 / self.rate_hz
        if init.ok and recent_fix and (_fast_jump(fast, self.cfg) if fast else is_jump(pred, init, fp_init, self.cfg)):
            # the body jumped (teleport, or lost and found elsewhere): restart the window at the new
            # pose rather than let the motion prior drag the frames on both sides of the jump
            self.resets += 1
            self._new_smoother()
            est = self._start(fp, init.pose, init.iterations, np.zeros(6), solved=True)
            est.reset = True
            return est
        if not init.ok and t - self._t_last_fix > self.cfg.max_predicted_s:
            # too long on the prior alone: declare the body lost until a frame fixes it again
            self._lose()
            return FixedLagEstimate(k, "failed", iterations=init.iterations, reset=True)
        pose0 = init.pose if init.ok else pred
        t_built = _time.perf_counter()
        last[0] = t_built - t_in
        graph = gtsam.NonlinearFactorGraph()
        carried = self._carry
        now = self._split(fp)
        reacquiring = bool(now.n and init.ok and t - self._t_last_unfixed <= REACQUIRE_FRAMES / self.rate_hz + 1e-9)
        # a well-determined frame enters as ONE compressed factor (engine/compress.py), else stacked
        comp = None
        if init.ok and now.n == fp.n and not reacquiring:
            comp = fast.compressed if fast is not None else compress_from(xk, self._fs, fp, init.pose, self.cfg)
        if composed and (comp is None or reacquiring):
            # a composed frame enters as its Gaussian only when it compresses; else (thin, too many wrong IDs,
            # re-acquisition) its timed planes keep their times: the exact path's factors (its start stays:
            # the composed planes are what that path's start moves them to, strobe_compensated)
            composed = False
            fp = fp_timed
            self._timed_frames.pop(k, None)
            now = self._split(fp)
            comp = None
            reacquiring = bool(now.n and reacquiring)
        if reacquiring:
            # re-acquisition after a gap: the frame's own solve decides its inliers, the prior enters after
            for f in reacquired_plane_factors(xk, now, init.pose, self.cfg):
                graph.add(f)
        elif comp is not None:
            # (a composed frame: the Gaussian of its timed planes on X(k), V(k) at that optimum, engine/timed.py;
            # information from the IRLS weights, as GTSAM's robust linearisation of the exact path and the batch's
            # timed Gaussians: with ρ″ the planes weighed less against the motion prior, docs/timed-planes.md)
            if composed:
                known = np.empty((12, 12))  # (its information on [X(k), V(k)], for the covariance mirror)
                graph.add(
                    timed_factor(k, fp_timed, comp.pose, self.vel_last, self.cfg, irls=TIMED_IRLS, information=known)
                )
            else:
                graph.add(comp.factor)
                known = comp.information
            pose0 = comp.pose  # the robust optimum: the graph starts where the frame's cost is least
        elif now.n:
            graph.add(plane_factor(xk, now, self.cfg))
        if carried is not None:
            # strobed planes of the previous frame lie between its state and this one
            graph.add(interpolated_plane_factor(self.k_last, self.t_last, k, t, carried, self.cfg))
        graph.add(motion_factor(self.k_last, self.t_last, k, t, self.cfg, self._q_psd))
        values = gtsam.Values()
        values.insert(xk, pose0)
        values.insert(vk, self.vel_last)
        status = "solved" if init.ok else "predicted"
        t_update = _time.perf_counter()
        last[1] = t_update - t_built
        info_s = getattr(self.smoother, "information_seconds", 0.0)  # (ChainWindow's covariance mirror)
        try:
            if comp is not None and not reacquiring and isinstance(self.smoother, ChainWindow):
                # the compressed prior (graph index 0) sits on X(k) inserted at its own centre: its information there
                # is H (a composed frame's Gaussian: formed at X(k), V(k) as inserted, its H on both)
                self.smoother.update(graph, values, {xk: t, vk: t}, known_information={0: known})
            else:
                self.smoother.update(graph, values, {xk: t, vk: t})
            pose = self.smoother.calculateEstimatePose3(xk)
            vel = self.smoother.calculateEstimateVector(vk)
        except (RuntimeError, IndexError):
            # indeterminate linear system or similar (GTSAM raises IndexError when ISAM2's delta lost a key after a
            # failed re-elimination): restart the window around the best state we have
            return self._reset(fp, pose0, init.iterations, status)
        # (not for strobed frames, fp_init is not fp: their own optimum rests on the previous twist, and the
        # test fired on most of them — measured 0.053 -> 0.073 mm lagged RMSE on optotrak_strobed)
        # (nor for composed frames, whose points rest on the previous twist in the same way, nor for a strobed
        # frame pushed before the start: fp_init is fp there, and its late markers made the test fire on the
        # second frame of every strobed take, which switched the lagged-covariance mirror off for good)
        timed = self.cfg.strobe_interpolation and fp_timed.strobed
        conflict_test = init.ok and self.cfg.adaptive_prior and fp_init is fp and not timed
        if conflict_test and self._conflicts(k, comp, pose, fp, init.pose):
            pose, vel = self._loosen_newest_motion(graph.size() - 1, k, t, pose, vel, fp_init, init.pose)
        mirror = getattr(self.smoother, "information_seconds", 0.0) - info_s  # lagged-covariance work
        last[2] = _time.perf_counter() - t_update - mirror
        last[3] = mirror
        est = self._after_update(k, t, pose, vel, status, init.iterations, measured=fp.n > 0)
        total = self._split_total
        for i in range(4):  # (the covariance's share of _after_update is in last[3] already)
            total[i] += last[i]
        if fp.n == 0 and self._extrapolate_output(est, t):
            self._gap_poses[k] = est.pose
        return est

    @staticmethod
    def _conflicts(k: int, comp, pose: gtsam.Pose3, fp: FramePlanes, own: gtsam.Pose3) -> bool:
        """:func:`~graphmocap.engine.graph.prior_conflict` of the newest frame; for a compressed frame from its
        factor (Δχ² = 2·error = ξᵀHξ about its robust optimum: a few µs instead of the planes' residuals)."""
        if comp is not None:
            xi = gtsam.Pose3.Logmap(comp.pose.between(pose))  # the factor's error vector Log(T̂⁻¹T)
            return float(xi @ comp.information @ xi) > CONFLICT_DELTA_CHI2  # Δχ² = ξᵀHξ
        return prior_conflict(pose, fp, own)

    def _loosen_newest_motion(
        self, position: int, k: int, t: float, pose: gtsam.Pose3, vel: np.ndarray, fp: FramePlanes, own: gtsam.Pose3
    ) -> tuple[gtsam.Pose3, np.ndarray]:
        """The newest frame's own planes contradict the motion prior (a burst of real motion the single
        PSD is too stiff for): replace the motion factor into it (``position`` in the update's graph) by one
        with a ``CONFLICT_Q_FACTOR``× larger PSD, up to ``CONFLICT_ROUNDS`` times, while the conflict lasts.
        Runs only on such frames (none on most takes)."""
        q = 1.0
        for _ in range(CONFLICT_ROUNDS):
            res = (
                self.smoother.last_result if isinstance(self.smoother, ChainWindow) else self.smoother.getISAM2Result()
            )
            old = res.getNewFactorsIndices()[position]
            q *= CONFLICT_Q_FACTOR
            loose = replace(self.cfg, q_rotation=self.cfg.q_rotation * q, q_translation=self.cfg.q_translation * q)
            graph = gtsam.NonlinearFactorGraph()
            graph.add(motion_factor(self.k_last, self.t_last, k, t, loose))
            try:
                self.smoother.update(graph, gtsam.Values(), {}, [int(old)])
                pose = self.smoother.calculateEstimatePose3(X(k))
                vel = self.smoother.calculateEstimateVector(V(k))
            except (RuntimeError, IndexError):
                break
            position = 0
            if not prior_conflict(pose, fp, own):
                break
        return pose, vel

    def _extrapolate_output(self, est: FixedLagEstimate, t: float) -> bool:
        """Zero-latency pose of a frame without planes: the world-frame constant-acceleration extrapolation
        from the latest fixes (:class:`~graphmocap.engine.gaps.GapExtrapolator`), not the motion prior's
        constant body twist, which curls a fast-spinning body's travel onto a circle (the graph is unchanged).

        Returns whether that pose came from a fit of the latest fixes (then its position is also the frame's
        lagged position, see :meth:`_leaving_pose`); with fewer fixes it extrapolates the filter's twist at constant
        velocity, as much a guess as the motion prior's screw, which the lagged output then keeps (a wheel
        turning on its axle follows the screw: measured on ``real_wheel_full``, 40.1 mm lagged RMSE against
        44.4 mm with those poses too)."""
        pose = self._gap_output.predict(t)
        if pose is not None:
            est.pose = pose
        return pose is not None and self._gap_output.fitted

    def _start(
        self, fp: FramePlanes, pose0: gtsam.Pose3, iterations: int, vel0: np.ndarray, solved: bool = False
    ) -> FixedLagEstimate:
        """(Re)start the window at frame ``fp`` with weak priors at ``pose0``/``vel0``.

        ``solved``: ``pose0`` is the frame's own solution, so the frame may enter compressed.
        """
        k, t = fp.frame, fp.time
        graph = gtsam.NonlinearFactorGraph()
        for f in first_state_priors(k, pose0, vel0, self.cfg):
            graph.add(f)
        now = self._split(fp)
        known = None
        comp = None
        if solved and self._timed and now.n < self.cfg.min_planes and fp.strobed:
            # timed planes at the start too, when too few are at the frame time to fix this pose (Lighthouse: EVERY
            # hit is timed, so the split left nothing on this pose and carried all to the next frame's
            # interpolation; the window's first states then came out 30–60 mm off and their twist a few rad/s,
            # which composed the next frames wrongly): moved to the frame time along vel0 and entered as the
            # frame's Gaussian, as every later frame
            fc = compensated_frame(fp, vel0)
            comp = compress_from(X(k), self._fs, fc, pose0, self.cfg)
            if comp is not None:
                self._carry = None
                self._timed_frames[k] = fc
                known = np.empty((12, 12))
                timed = timed_factor(k, fp, comp.pose, np.asarray(vel0, float), self.cfg, information=known)
        elif solved and now.n == fp.n:
            comp = compress_from(X(k), self._fs, fp, pose0, self.cfg)
        n_priors = graph.size()
        if comp is not None:
            graph.add(timed if known is not None else comp.factor)
            pose0 = comp.pose
        elif now.n:
            graph.add(plane_factor(X(k), now, self.cfg))
        values = gtsam.Values()
        values.insert(X(k), pose0)
        values.insert(V(k), vel0)
        self._window.clear()
        self._gap_poses.clear()
        self._gap_output.clear()
        try:
            if known is not None and isinstance(self.smoother, ChainWindow):
                self.smoother.update(graph, values, {X(k): t, V(k): t}, known_information={n_priors: known})
            else:
                self.smoother.update(graph, values, {X(k): t, V(k): t})
            pose = self.smoother.calculateEstimatePose3(X(k))
            vel = self.smoother.calculateEstimateVector(V(k))
        except (RuntimeError, IndexError):
            self._new_smoother()
            self.started = False
            return FixedLagEstimate(k, "failed", iterations=iterations, reset=True)
        self.started = True
        status = "solved" if fp.n >= self.cfg.min_planes else "predicted"
        return self._after_update(k, t, pose, vel, status, iterations, measured=fp.n > 0)

    def _compose(self, fp: FramePlanes) -> FramePlanes:
        """Frame ``fp`` with its timed planes moved to the frame time along ``vel_last`` (kept for diagnostics)."""
        fc = compensated_frame(fp, self.vel_last)
        self._timed_frames[fp.frame] = fc
        while len(self._timed_frames) > 2 * self.lag_frames + 8:  # (frames that left without diagnostics)
            del self._timed_frames[next(iter(self._timed_frames))]
        return fc

    def _lose(self) -> None:
        """Forget the body: the next well-determined frame starts a new track."""
        self.resets += 1
        self._new_smoother()
        self.started = False
        self._pending = None
        self._carry = None
        self._window.clear()
        self._gap_poses.clear()
        self.vel_last = np.zeros(6)

    def _split(self, fp: FramePlanes) -> FramePlanes:
        """Planes to put on this frame's pose now; strobed ones wait for the next state (``_carry``)."""
        self._carry = None
        if not self.cfg.strobe_interpolation or not fp.strobed:
            return fp
        at, later = strobe_split(fp)
        if not later.any():
            return fp
        self._carry = fp.subset(later)
        return fp.subset(at)

    def _reset(self, fp: FramePlanes, pose0: gtsam.Pose3, iterations: int, status: str) -> FixedLagEstimate:
        self.resets += 1
        self._new_smoother()
        est = self._start(fp, pose0, iterations, self.vel_last, solved=status == "solved")
        est.reset = True
        if est.status != "failed":
            est.status = status
        return est

    def _after_update(
        self, k: int, t: float, pose: gtsam.Pose3, vel: np.ndarray, status: str, iterations: int, measured: bool
    ) -> FixedLagEstimate:
        """Book-keeping after frame ``k``'s update (``measured``: it had planes); pops the frame leaving the window."""
        self.k_last, self.t_last, self.pose_last, self.vel_last = k, t, pose, np.asarray(vel, float)
        if measured:
            self._k_prev_measured, self._k_last_measured = self._k_last_measured, k
        if status == "solved":
            self._t_last_fix = t
            self._gap_output.add_fix(t, pose, self.vel_last)
        else:
            self._t_last_unfixed = t
        self._window.append((k, t))
        est = FixedLagEstimate(k, status, pose=pose, velocity=self.vel_last, iterations=iterations)
        if self.cfg.realtime_covariance:
            est.covariance = self._covariance(X(k))
        if len(self._window) > self.lag_frames:
            kl, _ = self._window.popleft()
            try:
                est.lagged_pose = self._leaving_pose(kl)
            except (RuntimeError, IndexError):
                # already marginalised (pushed frames skipped more than the lag): no smoothed output,
                # the caller keeps the frame's zero-latency estimate
                return est
            est.lagged_frame = kl
            if self.cfg.covariance:
                t_cov = _time.perf_counter()
                est.lagged_covariance = self._covariance(X(kl))
                self._split_last[3] += _time.perf_counter() - t_cov
        return est

    def _leaving_pose(self, kl: int) -> gtsam.Pose3:
        """Smoothed pose of frame ``kl`` as it leaves the window.

        A frame without planes that no later frame's planes have reached (a gap longer than the lag, or at
        the end of a take) has only the motion prior in the window: its estimate is the prior's constant-body-
        twist extrapolation, which curls a fast-spinning body's travel onto a circle (167 mm off after 27
        frames on ``spin_fast``). One later frame with planes fixes where the gap ends but not the velocity
        there, so the window still bends the path late and keeps the extrapolation (115 mm off on that
        frame); two fix both (1.8 mm on the next). So a frame without planes that fewer than two later frames
        with planes have reached leaves with its zero-latency position, the world-frame extrapolation fitted
        to the same fixes (:meth:`_extrapolate_output`: only where it had enough fixes to fit). Its rotation
        stays the window's: the screw's rotation is the constant angular velocity, which measured better than
        the fit's constant angular acceleration (``spin_fast`` 0.408° against 0.424° RMSE, ``real_wheel_full``
        11.93° against 12.73°). Raises as ``calculateEstimatePose3`` when ``kl`` is gone.
        """
        gap_pose = self._gap_poses.pop(kl, None)
        pose = self.smoother.calculateEstimatePose3(X(kl))
        if gap_pose is not None and self._k_prev_measured < kl:
            return gtsam.Pose3(pose.rotation(), gap_pose.translation())  # (the window's R, the fit's p)
        return pose

    def composed_frame(self, k: int, fp: FramePlanes) -> FramePlanes | None:
        """Frame ``k``'s planes ``fp`` as its Gaussian holds them when ``k`` was composed (timed planes moved to the
        frame time, ``T_k·Exp(δ ϖ_k)``, at the window's current twist ``ϖ_k``): an ordinary frame for the plane
        diagnostics (one compiled pass). None when ``k`` was not composed or its state is gone; call it right
        after :meth:`push` returned ``k`` as ``lagged_frame``."""
        if self._timed_frames.pop(k, None) is None:
            return None
        try:
            return compensated_frame(fp, self.smoother.calculateEstimateVector(V(k)))
        except (RuntimeError, IndexError):
            return None

    def strobed_residuals(self, k: int, fp: FramePlanes) -> np.ndarray | None:
        """Whitened residuals of frame ``k``'s strobed planes where the window's graph puts them — the WNOA
        interpolation between frame ``k``'s state and the next frame's — at the current estimate.

        For the plane diagnostics of the frame leaving the window (call right after :meth:`push` returned it as
        ``lagged_frame``, while both states are in the window); None when ``fp`` has no strobed plane, strobe
        interpolation is off, or a state is gone.
        """
        if not (self.cfg.strobe_interpolation and fp.strobed) or not self._window:
            return None
        if self._timed_frames.pop(k, None) is not None:
            # a composed frame: its timed planes on T_k·Exp(δ ϖ_k) at the window's estimate (its Gaussian's model)
            try:
                pose = self.smoother.calculateEstimatePose3(X(k))
                fc = compensated_frame(fp, self.smoother.calculateEstimateVector(V(k)))
            except (RuntimeError, IndexError):
                return None
            _, later = strobe_split(fp)
            return plane_residuals(pose, fc.normals[later], fc.offsets[later], fc.points[later]) / fc.sigmas[later]
        k1, t1 = self._window[0]  # the next frame's state: the strobed planes sit between the two
        try:
            values = gtsam.Values()
            values.insert(X(k), self.smoother.calculateEstimatePose3(X(k)))
            values.insert(V(k), self.smoother.calculateEstimateVector(V(k)))
            values.insert(X(k1), self.smoother.calculateEstimatePose3(X(k1)))
            values.insert(V(k1), self.smoother.calculateEstimateVector(V(k1)))
        except (RuntimeError, IndexError):
            return None
        return strobed_whitened_residuals(k, k1, t1, fp, values, self.cfg)

    def _covariance(self, key: int) -> np.ndarray | None:
        try:
            return np.asarray(self.smoother.marginalCovariance(key))
        except (RuntimeError, IndexError):
            return None

    def flush(self, final_updates: int = 0) -> list[tuple[int, gtsam.Pose3, np.ndarray | None]]:
        """Final (frame, pose, covariance) of the frames still in the window; empties the window.

        ``final_updates`` extra iSAM2 iterations (no new data) let the window converge fully, as an
        offline user would want at the end of a take; 0 keeps exactly the real-time estimates.
        """
        out = []
        for _ in range(final_updates if self.started else 0):
            try:
                self.smoother.update()
            except (RuntimeError, IndexError):
                break
        while self._window:
            kl, _ = self._window.popleft()
            try:
                pose = self._leaving_pose(kl)
            except (RuntimeError, IndexError):
                continue
            out.append((kl, pose, self._covariance(X(kl)) if self.cfg.covariance else None))
        return out


def _fast_jump(fast, cfg: SmootherConfig) -> bool:
    """:func:`~graphmocap.engine.init.is_jump` from the compiled start's figures (its inliers are ≥ 95 %)."""
    return fast.translation_from_prediction > cfg.jump_m or fast.rotation_from_prediction > cfg.jump_rad
