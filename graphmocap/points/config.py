"""Settings of marker tracking without a rigid body (``track --points``)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import numpy as np

__all__ = ["PointsConfig", "KERNELS"]

KERNELS = ("none", "huber", "cauchy", "tukey", "geman_mcclure")


@dataclass
class PointsConfig:
    """Settings of the per-marker baseline and smoothers (SI units).

    Attributes
    ----------
    min_planes : int, default 3
        Fewest planes (after the deviation filter / the robust kernel) for a frame to be ``solved``.
    max_cond : float, default 1e6
        The planes fix the point iff ``cond(Σ n nᵀ)`` (unit normals) is at most this.
    k : float, default 3.0
        Baseline deviation filter: drop planes whose ``|n·p − d|`` exceeds ``k`` × the mean (the document).
    filter_passes : int, default 1
        Solve → drop → solve repetitions.
    filter_floor_m : float, default 1e-9
        Deviations below this (m) are never dropped (rounding of an exact fit).
    weighted : bool, default False
        Baseline: weight planes by ``1/σ²``; False = the document's unweighted least squares.
    lag_s : float, default 0.1
        Fixed-lag: the lagged output of frame ``k`` uses the data up to ``t_k + lag_s``.
    q : float or "auto", default "auto"
        WNOA power spectral density of the marker's acceleration, (m/s²)²/Hz per axis; ``auto``: estimated
        per marker from the baseline's positions (:func:`graphmocap.engine.qestimate.estimate_wnoa_psd`).
    kernel : str, default "cauchy"
        Robust kernel on each plane (IRLS): none, huber, cauchy, tukey, geman_mcclure.
    kernel_param : float, default 3.0
        Kernel threshold in plane sigmas.
    default_plane_sigma_m : float, default 1e-4
        Plane sigma (m) where the take gives none (NaN or 0).
    prior_position_sigma_m, prior_velocity_sigma : float, default 1.0 m, 5.0 m/s
        Weak prior on the first state (centred on the first per-frame fix, zero velocity): it only fixes the
        gauge of an empty start.
    max_predicted_s : float, default 0.5
        A frame farther than this from the nearest ``solved`` frame (within the data the output may use) is
        ``failed``: the prior alone no longer says where the marker is.
    max_predicted_std_m : float, default 0.01
        A ``predicted`` frame whose largest reported std (x, y or z) exceeds this (m) is ``failed``: the prior
        alone no longer places the marker usefully (a marker out of view for a while).
    flag_weight : float, default 0.1
        A plane whose final robust weight is below this counts as rejected.
    irls_iterations : int, default 10
        Batch: re-weighting rounds at most (stops earlier when no weight moves by 1e-6).
    update_iterations : int, default 10
        Robust re-weighting rounds (at most) of each node's update in the forward filter.
    q_floor : float, default 1e-5
        Smallest ``q`` that ``auto`` returns.
    prior_gate : float, default 5.0
        Forward filter: where more than half of a node's planes (at least 3) lie farther than this many predicted
        spreads from the motion prior's prediction, the prediction is loosened (the single ``q`` is too stiff
        for that stretch of motion, e.g. after a gap; :func:`graphmocap.points._kernels.forward_filter`). Only after at
        least one frame without an accepted plane, so that a one-frame label swap is rejected. 0 disables.
    gap_q_window_s : float, default 0.05
        The steps across frames without planes use the larger of ``q`` and the local motion's PSD, estimated
        causally over the last ~this many seconds: fixed-lag and ``live --points`` from the filtered positions of
        the solved frames (:func:`graphmocap.points._stream._local_q_update`), the batch from the consistent
        per-frame fixes (:func:`graphmocap.points._kernels.local_q_series`). A take-wide ``q`` is too stiff for a
        swinging foot out of view, and its std too small. 0 disables.
    """

    min_planes: int = 3
    max_cond: float = 1e6
    k: float = 3.0
    filter_passes: int = 1
    filter_floor_m: float = 1e-9
    weighted: bool = False
    lag_s: float = 0.1
    q: float | str = "auto"
    kernel: str = "cauchy"
    kernel_param: float = 3.0
    default_plane_sigma_m: float = 1e-4
    prior_position_sigma_m: float = 1.0
    prior_velocity_sigma: float = 5.0
    max_predicted_s: float = 0.5
    max_predicted_std_m: float = 0.01
    flag_weight: float = 0.1
    irls_iterations: int = 10
    update_iterations: int = 10
    q_floor: float = 1e-5
    prior_gate: float = 5.0
    gap_q_window_s: float = 0.05

    def __post_init__(self) -> None:
        if self.kernel not in KERNELS:
            raise ValueError(f"unknown robust kernel {self.kernel!r}; choose one of {', '.join(KERNELS)}")
        if isinstance(self.q, str):
            if self.q != "auto":
                raise ValueError(f"points setting q must be a positive number or 'auto', got {self.q!r}")
        elif not (np.isfinite(self.q) and self.q > 0):
            raise ValueError(f"points setting q must be positive, got {self.q}")
        else:
            self.q = float(self.q)
        for name in ("max_cond", "k", "lag_s", "kernel_param", "default_plane_sigma_m", "prior_position_sigma_m"):
            v = float(getattr(self, name))
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"points setting {name} must be positive, got {v}")
        for name in ("prior_velocity_sigma", "max_predicted_s", "q_floor", "max_predicted_std_m"):
            v = float(getattr(self, name))
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"points setting {name} must be positive, got {v}")
        if not (np.isfinite(float(self.gap_q_window_s)) and float(self.gap_q_window_s) >= 0):
            raise ValueError(f"points setting gap_q_window_s must be >= 0, got {self.gap_q_window_s}")
        if int(self.min_planes) < 3:
            raise ValueError(f"points setting min_planes must be >= 3 (a point has 3 unknowns), got {self.min_planes}")

    @property
    def q_is_auto(self) -> bool:
        return isinstance(self.q, str)

    @classmethod
    def from_dict(cls, d: dict | None) -> PointsConfig:
        """Build from a mapping; unknown keys are an error."""
        d = dict(d or {})
        unknown = sorted(set(d) - {f.name for f in fields(cls)})
        if unknown:
            raise ValueError(f"unknown points setting(s): {', '.join(unknown)}")
        return cls(**d)

    @classmethod
    def from_settings(cls, settings: dict | None, **overrides) -> PointsConfig:
        """The points settings implied by solver settings (the layout of ``configs/solvers/*.yaml``).

        From ``baseline``: ``k``, ``filter_passes``, ``filter_floor_m``, ``weighted``; from ``smoother``:
        ``lag_s``, ``q_translation`` (→ ``q``), ``kernel``, ``kernel_param``, ``default_plane_sigma_m``,
        ``max_predicted_s``, ``flag_weight``, ``prior_linear_velocity_sigma`` (→ ``prior_velocity_sigma``),
        ``prior_translation_sigma`` (→ ``prior_position_sigma_m``); an optional ``points`` section and
        ``overrides`` win. Other keys of those sections concern bodies and are ignored here.
        """
        settings = settings or {}
        d: dict = {}
        base = settings.get("baseline") or {}
        for key in ("k", "filter_passes", "filter_floor_m", "weighted"):
            if key in base:
                d[key] = base[key]
        sm = settings.get("smoother") or {}
        mapping = {
            "lag_s": "lag_s",
            "q_translation": "q",
            "kernel": "kernel",
            "kernel_param": "kernel_param",
            "default_plane_sigma_m": "default_plane_sigma_m",
            "max_predicted_s": "max_predicted_s",
            "flag_weight": "flag_weight",
            "prior_linear_velocity_sigma": "prior_velocity_sigma",
            "prior_translation_sigma": "prior_position_sigma_m",
        }
        for src, dst in mapping.items():
            if src in sm:
                d[dst] = sm[src]
        d.update(settings.get("points") or {})
        d.update({k: v for k, v in overrides.items() if v is not None})
        return cls.from_dict(d)

    def to_dict(self) -> dict:
        return asdict(self)
