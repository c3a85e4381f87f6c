"""Paired calibration: projective sensors fitted to (known 3D point, reading) pairs, and a held-out 3D check.

Per sensor: :func:`~graphmocap.calib.dlt.dlt_projective` starts the 2×4 matrix; Gauss–Newton then refines
it together with the distortion terms on the reading residuals ``r = u − û(X; P, k)`` with a Huber kernel
(iteratively re-weighted; the scale ``σ̂`` from the median absolute residual), and pairs with
``|r| > reject_sigma·σ̂`` are rejected before a last refit. The matrix moves on the unit sphere of
``vec(P)`` (7 tangent coordinates), so the scale gauge never makes the normal equations singular.

Reported: residual RMS (reading units, accepted pairs), the std of every parameter (normalised matrix
entries and distortion terms, ``σ̂²(JᵀWJ)⁻¹`` mapped through the tangent basis), pairs used and rejected.

:func:`triangulate` intersects the planes of all sensors that read a marker (least squares ``n·X = d``,
with distortion re-evaluated at the estimate), which is the held-out check: 3D error against the
reference points of trials (or frames) not used in the fit.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from graphmocap.calib.dlt import DLT_MIN_PAIRS, DegenerateCalibration, dlt_projective
from graphmocap.core.projective import DISTORTION_KEYS, ProjectiveCamera, normalise_matrix

__all__ = [
    "SensorFit",
    "PairedTrial",
    "PairedCalibration",
    "fit_sensor",
    "triangulate",
    "calibrate_paired",
]

_HUBER_K = 1.345  # Huber threshold in units of σ̂ (95 % efficiency)
_MAD_TO_SIGMA = 1.4826


@dataclass(frozen=True)
class SensorFit:
    """One sensor's paired fit.

    Attributes
    ----------
    camera : the fitted :class:`ProjectiveCamera` (``noise_px`` = the robust residual scale σ̂)
    rms : residual RMS of the accepted pairs (reading units)
    matrix_std : (2, 4) std of the normalised matrix entries
    distortion_std : dict term → std
    pairs : pairs used; rejected : pairs rejected as outliers
    iterations : Gauss–Newton iterations
    """

    camera: ProjectiveCamera
    rms: float
    matrix_std: np.ndarray
    distortion_std: dict
    pairs: int
    rejected: int
    iterations: int

    def to_json(self) -> dict:
        return {
            "camera": int(self.camera.id),
            "rms": float(self.rms),
            "pairs": int(self.pairs),
            "rejected": int(self.rejected),
            "iterations": int(self.iterations),
            "matrix": self.camera.matrix.tolist(),
            "matrix_std": self.matrix_std.tolist(),
            "distortion": dict(self.camera.distortion),
            "distortion_std": {k: float(v) for k, v in self.distortion_std.items()},
        }


def _tangent_basis(p: np.ndarray) -> np.ndarray:
    """(8, 7) orthonormal basis of the tangent space of the unit sphere at ``p`` (8,)."""
    q, _ = np.linalg.qr(np.hstack([p[:, None], np.eye(8)]))
    return q[:, 1:8]


def _predict(X: np.ndarray, p: np.ndarray, terms: Sequence[str], coef: np.ndarray, ref: dict) -> np.ndarray:
    cam = ProjectiveCamera(0, p.reshape(2, 4), {**ref, **dict(zip(terms, coef, strict=True))})
    u = cam.ideal_reading(X)
    if terms:
        u = u + cam.distortion_of(u, cam.along(X))  # û = u* + Δ(u*, v)
    return u


def fit_sensor(
    cam_id: int,
    points: np.ndarray,
    readings: np.ndarray,
    *,
    distortion: Sequence[str] = (),
    reference: dict | None = None,
    reject_sigma: float = 5.0,
    max_iterations: int = 50,
    tol: float = 1e-12,
) -> SensorFit:
    """Fit one sensor to its pairs (DLT, then robust Gauss–Newton with ``distortion`` terms).

    Parameters
    ----------
    cam_id : the sensor's camera ID
    points : (N, 3) reference points (m); readings : (N,) its readings of them
    distortion : terms of :data:`~graphmocap.core.projective.DISTORTION_KEYS` to estimate (``center`` is the
        median reading, ``scale`` half the reading spread, unless ``reference`` gives them)
    reference : ``{"center": .., "scale": ..}`` (reading units) of the distortion polynomial
    reject_sigma : pairs with ``|r| > reject_sigma·σ̂`` are rejected (σ̂ the robust scale)

    Raises
    ------
    DegenerateCalibration
        Too few pairs or a degenerate point set (see :func:`dlt_projective`), or too few pairs for the
        distortion terms as well.
    """
    terms = tuple(distortion)
    bad = sorted(set(terms) - set(DISTORTION_KEYS))
    if bad:
        raise ValueError(f"unknown distortion term(s) {bad}; choose from {', '.join(DISTORTION_KEYS)}")
    X = np.asarray(points, float).reshape(-1, 3)
    u = np.asarray(readings, float).reshape(-1)
    ok = np.all(np.isfinite(X), axis=1) & np.isfinite(u)
    X, u = X[ok], u[ok]
    n_par = 7 + len(terms)
    if X.shape[0] < max(DLT_MIN_PAIRS, n_par + 1):
        raise DegenerateCalibration(f"sensor {cam_id}: {X.shape[0]} pairs, {max(DLT_MIN_PAIRS, n_par + 1)} needed")
    try:
        P0 = dlt_projective(X, u)
    except DegenerateCalibration as exc:
        raise DegenerateCalibration(f"sensor {cam_id}: {exc}") from None
    ref = {}
    if terms:
        lo, hi = np.min(u), np.max(u)
        ref = {"center": float(np.median(u)), "scale": float(max((hi - lo) / 2.0, 1e-12))}
        ref.update({k: float(v) for k, v in (reference or {}).items() if k in ("center", "scale")})
    p = P0.reshape(8).copy()
    coef = np.zeros(len(terms))
    keep = np.ones(X.shape[0], bool)
    iterations = 0
    for stage in range(2):  # robust fit, rejection, refit
        for _ in range(max_iterations):
            iterations += 1
            r = u[keep] - _predict(X[keep], p, terms, coef, ref)
            sigma = max(_MAD_TO_SIGMA * float(np.median(np.abs(r))), 1e-300)
            a = np.abs(r) / sigma
            w = np.where(a <= _HUBER_K, 1.0, _HUBER_K / np.maximum(a, 1e-300))  # Huber weights
            B = _tangent_basis(p)
            J = _jacobian(X[keep], p, B, terms, coef, ref)  # dû/dθ, θ = (δ on the sphere, coefficients)
            JW = J * w[:, None]
            H = JW.T @ J
            g = JW.T @ r
            try:
                step = np.linalg.solve(H, g)  # (JᵀWJ) Δθ = JᵀW r
            except np.linalg.LinAlgError:
                raise DegenerateCalibration(f"sensor {cam_id}: singular normal equations") from None
            p = p + B @ step[:7]
            p /= np.linalg.norm(p)
            coef = coef + step[7:]
            if np.max(np.abs(step)) < tol * (1.0 + np.max(np.abs(np.concatenate([p, coef])))):
                break
        r_all = u - _predict(X, p, terms, coef, ref)
        r = r_all[keep]
        sigma = _MAD_TO_SIGMA * float(np.median(np.abs(r)))
        if stage == 0:
            new_keep = np.abs(r_all) <= reject_sigma * max(sigma, 1e-300) if sigma > 0 else np.ones_like(keep)
            if new_keep.sum() < n_par + 1:
                raise DegenerateCalibration(f"sensor {cam_id}: too few pairs left after rejection")
            if np.array_equal(new_keep, keep):
                break
            keep = new_keep
    # covariance σ̂² (JᵀWJ)⁻¹ on the accepted pairs (unit weights: Huber weights ~1 there)
    r = u[keep] - _predict(X[keep], p, terms, coef, ref)
    dof = max(int(keep.sum()) - n_par, 1)
    s2 = float(r @ r) / dof
    B = _tangent_basis(p)
    J = _jacobian(X[keep], p, B, terms, coef, ref)
    cov = s2 * np.linalg.pinv(J.T @ J)
    cov_p = B @ cov[:7, :7] @ B.T
    Pn = normalise_matrix(p.reshape(2, 4), X[keep])
    cam = ProjectiveCamera(
        int(cam_id), Pn, {**ref, **{t: float(c) for t, c in zip(terms, coef, strict=True)}}, float(np.sqrt(s2))
    )
    return SensorFit(
        cam,
        float(np.sqrt(np.mean(r * r))),
        np.sqrt(np.maximum(np.diag(cov_p), 0.0)).reshape(2, 4),
        {t: float(np.sqrt(max(cov[7 + i, 7 + i], 0.0))) for i, t in enumerate(terms)},
        int(keep.sum()),
        int((~keep).sum()),
        iterations,
    )


def _jacobian(X, p, B, terms, coef, ref) -> np.ndarray:
    """(N, 7 + K) ``dû/dθ`` by central differences (tangent steps on the sphere, then the coefficients)."""
    n = 7 + len(terms)
    J = np.empty((X.shape[0], n))
    h = 1e-6
    for j in range(n):
        if j < 7:
            dp = B[:, j] * h
            up = _predict(X, (p + dp) / np.linalg.norm(p + dp), terms, coef, ref)
            um = _predict(X, (p - dp) / np.linalg.norm(p - dp), terms, coef, ref)
        else:
            e = np.zeros(len(terms))
            e[j - 7] = h
            up = _predict(X, p, terms, coef + e, ref)
            um = _predict(X, p, terms, coef - e, ref)
        J[:, j] = (up - um) / (2 * h)  # ∂û/∂θ_j ≈ (û(θ + h) − û(θ − h)) / 2h
    return J


def triangulate(cams: Sequence[ProjectiveCamera], readings: np.ndarray, iterations: int = 3) -> np.ndarray:
    """Least-squares point of the planes of ``readings`` (S,) of ``cams`` (NaN: not read); NaN with < 3 planes.

    With distortion the planes are re-evaluated at the estimate ``iterations`` times.
    """
    u = np.asarray(readings, float).reshape(-1)
    have = np.flatnonzero(np.isfinite(u))
    if have.size < 3:
        return np.full(3, np.nan)
    X = None
    for it in range(iterations if any(cams[i].has_distortion for i in have) else 1):
        N = np.empty((have.size, 3))
        d = np.empty(have.size)
        for row, i in enumerate(have):
            n, dd = cams[i].plane_of(u[i : i + 1], None if X is None else X[None, :])
            N[row], d[row] = n[0], dd[0]
        if np.linalg.cond(N) > 1e10:
            return np.full(3, np.nan)
        X = np.linalg.lstsq(N, d, rcond=None)[0]  # min Σ (n·X − d)²
        del it
    return X


@dataclass(frozen=True)
class PairedTrial:
    """One trial's pairs: readings (F, M, S) (NaN: none) and reference points (F, M, 3) m (NaN: none)."""

    readings: np.ndarray
    points: np.ndarray
    name: str = ""

    def __post_init__(self) -> None:
        r, p = np.asarray(self.readings, float), np.asarray(self.points, float)
        if r.ndim != 3 or p.ndim != 3 or p.shape[2] != 3 or r.shape[:2] != p.shape[:2]:
            raise ValueError(
                f"trial {self.name!r}: readings {r.shape} (frames, markers, sensors) and points {p.shape} "
                "(frames, markers, 3) do not pair"
            )


@dataclass
class PairedCalibration:
    """The result of :func:`calibrate_paired`: per-sensor fits, the failures, and the held-out check."""

    fits: dict[int, SensorFit]
    failed: dict[int, str]
    holdout: dict = field(default_factory=dict)
    seconds: float = float("nan")

    def to_json(self) -> dict:
        return {
            "sensors": [f.to_json() for f in self.fits.values()],
            "failed": {str(k): v for k, v in self.failed.items()},
            "holdout": self.holdout,
            "seconds": self.seconds,
        }

    def lines(self) -> list[str]:
        out = ["sensor  pairs  rejected  rms      max matrix std (rel)  distortion"]
        for sid, f in self.fits.items():
            rel = float(np.max(f.matrix_std))  # entries of a unit-norm matrix
            dist = ", ".join(f"{k}={f.camera.distortion[k]:.4g}±{f.distortion_std[k]:.2g}" for k in f.distortion_std)
            out.append(f"{sid:6d}  {f.pairs:5d}  {f.rejected:8d}  {f.rms:.4g}  {rel:.3g}  {dist or '-'}")
        for sid, why in self.failed.items():
            out.append(f"{sid:6d}  not calibrated: {why}")
        h = self.holdout
        if h:
            out.append(
                f"held-out check ({h['split']}): {h['points']} points, 3D RMS {h['rms_m'] * 1e3:.4g} mm, "
                f"max {h['max_m'] * 1e3:.4g} mm"
            )
        return out


def _pairs(trials: Sequence[PairedTrial], s: int) -> tuple[np.ndarray, np.ndarray]:
    X, u = [], []
    for t in trials:
        r = np.asarray(t.readings, float)[:, :, s].reshape(-1)
        p = np.asarray(t.points, float).reshape(-1, 3)
        ok = np.isfinite(r) & np.all(np.isfinite(p), axis=1)
        X.append(p[ok])
        u.append(r[ok])
    return np.concatenate(X) if X else np.zeros((0, 3)), np.concatenate(u) if u else np.zeros(0)


def _fit_all(trials, sensor_ids, distortion) -> tuple[dict[int, SensorFit], dict[int, str]]:
    fits, failed = {}, {}
    for s, sid in enumerate(sensor_ids):
        X, u = _pairs(trials, s)
        try:
            fits[int(sid)] = fit_sensor(int(sid), X, u, distortion=distortion)
        except DegenerateCalibration as exc:
            failed[int(sid)] = str(exc)
    return fits, failed


def _check(trials, sensor_ids, fits) -> tuple[int, float, float]:
    errs = []
    cams = [fits.get(int(sid)) for sid in sensor_ids]
    for t in trials:
        R = np.asarray(t.readings, float)
        P = np.asarray(t.points, float)
        for f in range(R.shape[0]):
            for m in range(R.shape[1]):
                if not np.all(np.isfinite(P[f, m])):
                    continue
                use = [i for i, c in enumerate(cams) if c is not None and np.isfinite(R[f, m, i])]
                if len(use) < 3:
                    continue
                X = triangulate([cams[i].camera for i in use], R[f, m, use])
                if np.all(np.isfinite(X)):
                    errs.append(float(np.linalg.norm(X - P[f, m])))
    e = np.asarray(errs)
    if not e.size:
        return 0, float("nan"), float("nan")
    return int(e.size), float(np.sqrt(np.mean(e * e))), float(np.max(e))


def calibrate_paired(
    trials: Sequence[PairedTrial],
    sensor_ids: Sequence[int],
    *,
    distortion: Sequence[str] = (),
    holdout_fraction: float = 0.25,
) -> PairedCalibration:
    """Calibrate every sensor from paired trials, with a held-out 3D check.

    The held-out check fits on all trials but the last and triangulates the last one's markers; with one
    trial it fits on the first ``1 − holdout_fraction`` of its frames and checks the rest. The returned fits
    use every trial. A sensor that cannot be fitted (too few pairs, degenerate points) is listed in
    ``failed`` with the reason, never dropped silently.
    """
    import time

    t0 = time.perf_counter()
    trials = list(trials)
    if not trials:
        raise ValueError("calibrate_paired: no trials")
    n_s = {np.asarray(t.readings).shape[2] for t in trials}
    if n_s != {len(sensor_ids)}:
        raise ValueError(f"calibrate_paired: trials have {sorted(n_s)} sensors, sensor_ids {len(sensor_ids)}")
    if len(trials) >= 2:
        train, test, split = trials[:-1], trials[-1:], f"fit on {len(trials) - 1} trial(s), checked on the last"
    else:
        t = trials[0]
        k = int(round(np.asarray(t.readings).shape[0] * (1.0 - holdout_fraction)))
        train = [PairedTrial(t.readings[:k], t.points[:k], t.name)]
        test = [PairedTrial(t.readings[k:], t.points[k:], t.name)]
        split = f"fit on frames [0, {k}), checked on the remaining {np.asarray(t.readings).shape[0] - k}"
    holdout: dict = {"split": split}
    try:
        hfits, _ = _fit_all(train, sensor_ids, distortion)
        n, rms, mx = _check(test, sensor_ids, hfits)
        holdout.update(points=n, rms_m=rms, max_m=mx)
    except ValueError as exc:  # pragma: no cover - reported, not raised
        holdout.update(points=0, rms_m=float("nan"), max_m=float("nan"), error=str(exc))
    fits, failed = _fit_all(trials, sensor_ids, distortion)
    return PairedCalibration(fits, failed, holdout, time.perf_counter() - t0)
