"""Settings of the factor-graph smoothers (fixed-lag and batch)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import numpy as np

__all__ = ["SmootherConfig"]

KERNELS = ("none", "huber", "cauchy", "tukey", "geman_mcclure")


@dataclass
class SmootherConfig:
    """Settings shared by :class:`~graphmocap.engine.fixed_lag.tracker.FixedLagTracker` and the batch smoother.

    Attributes
    ----------
    lag_s : float
        Fixed-lag window length (s).
    q_rotation : float or "auto"
        WNOA power spectral density of the angular acceleration, (rad/s²)²/Hz, per axis. ``auto``
        estimates it per body from the baseline's per-frame track of the take
        (:func:`graphmocap.engine.qestimate.estimate_wnoa_psd`); a live
        :class:`~graphmocap.engine.fixed_lag.tracker.FixedLagTracker` needs numbers.
    q_translation : float or "auto"
        WNOA power spectral density of the linear acceleration, (m/s²)²/Hz, per axis.
    kernel : str
        Robust kernel on each plane: none, huber, cauchy, tukey or geman_mcclure.
    kernel_param : float
        Kernel threshold in units of the plane sigma.
    default_plane_sigma_m : float
        Plane sigma (m) where the take gives none.
    plane_sigma_scale : float or "auto"
        Factor on every plane sigma (offline tracking). ``auto``: the variance factor of the per-frame solves'
        residuals where the data's noise is off the declared one by more than a factor of two, else 1
        (:mod:`graphmocap.engine.noise`); a live tracker uses the declared sigmas.
    prior_rotation_sigma, prior_translation_sigma : float
        Weak prior on the first pose (rad, m) — it only fixes the gauge of an empty start.
    prior_angular_velocity_sigma, prior_linear_velocity_sigma : float
        Prior on the first velocity (rad/s, m/s), centred on zero.
    min_planes : int
        A frame with fewer planes is carried by the motion prior (status ``predicted``).
    newton_init : bool
        Initialise each well-determined frame with the per-frame Newton solve.
    init_reject_k : float
        Planes deviating more than ``k ×`` the mean deviation are left out of the Newton initialisation
        (they stay in the graph, where the robust kernel decides).
    relinearize_threshold : float
        iSAM2 relinearisation threshold.
    relinearize_threshold_velocity : float
        Fixed-lag with ``chain_window``: iSAM2 relinearisation threshold of the velocity states (m/s,
        rad/s); ``relinearize_threshold`` then applies to the poses only. The newest velocities move by
        0.01–0.05 per frame, so 0.01 re-linearised four states on almost every frame; 0.1 measured −24 %
        CPU per body-frame with lagged and zero-latency RMSE within +0.2 % on the twelve shipped scenarios
        (0.05: −16 %, within ±0.1 %).
    relinearize_skip : int
        iSAM2 relinearisation interval (updates).
    covariance : bool
        Compute 6×6 marginal covariances of the output poses (batch; fixed-lag: the lagged output).
    realtime_covariance : bool
        Fixed-lag: also the marginal covariance of the zero-latency pose (≈0.4 ms per frame more).
    flag_weight : float
        A plane whose final robust weight is below this is reported as flagged.
    max_iterations : int
        Batch: Gauss–Newton iterations at most.
    tolerance : float
        Batch: stop when the relative decrease of the error is below this (1e-7: the poses then move
        by far less than a micrometre per iteration).
    adaptive_prior : bool
        Where a frame's own planes contradict the smoothed pose (the single PSD is too stiff for a burst of
        real motion), loosen the motion prior there and re-solve (batch:
        :func:`graphmocap.engine.batch.problem.loosen_where_the_prior_conflicts`; fixed-lag: the motion factor into
        the newest frame).
    graduated : bool or "auto"
        Batch: graduated non-convexity — optimise with the convex Huber loss first, then with ``kernel``
        (robust convergence from a poor start; see :func:`graphmocap.engine.batch.problem.solve_graduated`).
        ``auto``: for the kernels of bounded loss (tukey, geman_mcclure), whose far-off planes have no pull
        left; ``true``: for every non-convex kernel (cauchy too).
    final_least_squares : bool
        Batch: Baarda's data snooping (:mod:`graphmocap.engine.batch.snooping`) — least squares on every plane, each
        plane's whitened residual tested against a Bonferroni threshold over the body's planes; when one fails,
        the robust solve with ``kernel`` decides the outliers and least squares on the planes that pass is the
        output. Off: the robust M-estimate is the output.
    strobe_interpolation : bool
        Use WNOA interpolation for planes whose time differs from their frame time.
    timed_planes : str
        How such timed planes enter (with ``strobe_interpolation``): ``compressed`` — moved to the frame time
        along the twist at the linearisation point, the frame then ONE compressed factor
        (:mod:`graphmocap.engine.timed`); ``exact`` — stacked factors on GTSAM's WNOA interpolation.
    jump_m, jump_rad : float
        A well-determined frame this far (m, rad) from the motion-prior prediction is a jump of the body
        (teleport): the smoother restarts there instead of dragging the frames around it.
    max_predicted_s : float
        Fixed-lag: after this long without a well-determined frame the body is declared lost (status
        ``failed``) until a frame fixes it again; the prior alone no longer says where it is.
    compressed_factors : bool
        Summarise each well-determined frame by ONE built-in factor, its robust per-frame optimum and
        information (:mod:`graphmocap.engine.compress`), found by one compiled call per frame; off: every
        frame keeps the stacked point-on-plane ``CustomFactor`` (the reference, and the old path).
    compress_min_planes : int
        A frame is compressed only with at least this many planes within 5 σ of its robust optimum.
    compress_min_inliers : float
        ... and only if that is at least this fraction of its planes (else it keeps the stacked factor).
    chain_window : bool
        Fixed-lag: drive ``gtsam.ISAM2`` as a time-ordered chain (:class:`~graphmocap.engine.fixed_lag.window.ChainWindow`)
        instead of ``gtsam.IncrementalFixedLagSmoother``, whose reordering re-eliminates the whole window
        every ~20 frames.
    """

    lag_s: float = 0.1
    q_rotation: float | str = "auto"
    q_translation: float | str = "auto"
    kernel: str = "cauchy"
    kernel_param: float = 3.0
    default_plane_sigma_m: float = 1e-4
    plane_sigma_scale: float | str = "auto"
    prior_rotation_sigma: float = 1.0
    prior_translation_sigma: float = 1.0
    prior_angular_velocity_sigma: float = 10.0
    prior_linear_velocity_sigma: float = 5.0
    min_planes: int = 6
    newton_init: bool = True
    init_reject_k: float = 3.0
    relinearize_threshold: float = 0.01
    relinearize_threshold_velocity: float = 0.1
    relinearize_skip: int = 1
    covariance: bool = True
    realtime_covariance: bool = False
    flag_weight: float = 0.1
    max_iterations: int = 20
    tolerance: float = 1e-7
    adaptive_prior: bool = True
    graduated: bool | str = "auto"
    final_least_squares: bool = True
    strobe_interpolation: bool = True
    timed_planes: str = "compressed"
    jump_m: float = 0.05
    jump_rad: float = 0.5
    max_predicted_s: float = 0.5
    compressed_factors: bool = True
    compress_min_planes: int = 12
    compress_min_inliers: float = 0.8
    chain_window: bool = True

    def __post_init__(self) -> None:
        if self.kernel not in KERNELS:
            raise ValueError(f"unknown robust kernel {self.kernel!r}; choose one of {', '.join(KERNELS)}")
        if isinstance(self.plane_sigma_scale, str):
            if self.plane_sigma_scale != "auto":
                raise ValueError(
                    f"solver setting plane_sigma_scale must be a positive number or 'auto', got {self.plane_sigma_scale!r}"
                )
        elif not (np.isfinite(self.plane_sigma_scale) and self.plane_sigma_scale > 0):
            raise ValueError(f"solver setting plane_sigma_scale must be positive, got {self.plane_sigma_scale}")
        else:
            self.plane_sigma_scale = float(self.plane_sigma_scale)
        if self.timed_planes not in ("exact", "compressed"):
            raise ValueError(f"solver setting timed_planes must be 'exact' or 'compressed', got {self.timed_planes!r}")
        if isinstance(self.graduated, str) and self.graduated != "auto":
            raise ValueError(f"solver setting graduated must be true, false or 'auto', got {self.graduated!r}")
        for name in ("q_rotation", "q_translation"):
            v = getattr(self, name)
            if isinstance(v, str):
                if v != "auto":
                    raise ValueError(f"solver setting {name} must be a positive number or 'auto', got {v!r}")
                continue
            setattr(self, name, float(v))
        for name in ("lag_s", "kernel_param", "default_plane_sigma_m") + tuple(
            n for n in ("q_rotation", "q_translation") if not isinstance(getattr(self, n), str)
        ):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"solver setting {name} must be positive, got {v}")

    @property
    def timed_compressed(self) -> bool:
        """Timed planes take the compressed path (``timed_planes: compressed``, interpolation and compression on)."""
        return bool(self.strobe_interpolation and self.compressed_factors and self.timed_planes == "compressed")

    @property
    def q_is_auto(self) -> bool:
        """Either PSD is still ``auto`` (to be estimated from the take)."""
        return isinstance(self.q_rotation, str) or isinstance(self.q_translation, str)

    @property
    def q_psd(self) -> np.ndarray:
        """(6,) WNOA PSD diagonal in GTSAM's Pose3 tangent order ``[ω, v]``."""
        if self.q_is_auto:
            raise ValueError("q_rotation/q_translation are 'auto': estimate them from the take first")
        return np.array([self.q_rotation] * 3 + [self.q_translation] * 3, dtype=float)

    @classmethod
    def from_dict(cls, d: dict | None) -> SmootherConfig:
        """Build from a mapping (e.g. a ``configs/solvers/*.yaml`` section); unknown keys are an error."""
        d = dict(d or {})
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown smoother setting(s): {', '.join(unknown)}")
        return cls(**d)

    def to_dict(self) -> dict:
        return asdict(self)
