"""Robust kernels (M-estimators) in numpy, identical to GTSAM's ``noiseModel.mEstimator`` definitions.

Every kernel acts on a *whitened* residual ``u = e / σ`` (dimensionless) with threshold ``k`` in the
same units (multiples of σ). For each kernel this module gives the loss ``ρ(u)`` and the IRLS weight
``w(u) = ρ'(u) / u``, element-wise and vectorised, with the conventions of GTSAM 4.3:

============== ======================================== ==================================
kernel         ρ(u)                                      w(u)
============== ======================================== ==================================
none           u²/2                                      1
huber          u²/2 if |u| ≤ k else k|u| − k²/2          1 if |u| ≤ k else k/|u|
cauchy         k²/2 · log(1 + u²/k²)                     k² / (k² + u²)
tukey          k²/6 · (1 − (1 − u²/k²)³) if |u| ≤ k      (1 − u²/k²)² if |u| ≤ k
               else k²/6                                 else 0
geman_mcclure  k²u² / (2 (k² + u²))                      k⁴ / (k² + u²)²
============== ======================================== ==================================

The curvature ``ρ″(u)`` (:func:`curvature`) is what a frame's *information* needs (the compressed
frame factor, :mod:`factors.compressed`): ``1``; ``1`` inside / ``0`` outside (huber);
``k²(k² − u²)/(k² + u²)²`` (cauchy); ``(1 − s)(1 − 5s)``, ``s = u²/k²``, inside / ``0`` outside (tukey);
``k⁴(k² − 3u²)/(k² + u²)³`` (geman_mcclure). It is negative beyond the kernel's inflection point.

``ρ(0) = 0`` for every kernel, so a factor whose error is ``Σ ρ(u_i)`` has the same error as a
GTSAM factor with ``noiseModel.Robust`` (GTSAM's robust error *is* ``ρ`` of the whitened residual).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gtsam
import numpy as np

__all__ = [
    "KERNELS",
    "DEFAULT_KERNEL_PARAMS",
    "resolve_kernel",
    "kernel_functions",
    "kernel_split",
    "rho",
    "weight",
    "curvature",
    "gtsam_mestimator",
    "robust_noise_model",
]

KERNELS = ("none", "huber", "cauchy", "tukey", "geman_mcclure")

# GTSAM's / the robust-statistics literature's usual thresholds (95 % Gaussian efficiency); used when
# the caller passes ``kernel_param=None``.
DEFAULT_KERNEL_PARAMS = {"none": 1.0, "huber": 1.345, "cauchy": 2.3849, "tukey": 4.6851, "geman_mcclure": 1.0}

KernelFn = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
Fn = Callable[[np.ndarray], np.ndarray]


def resolve_kernel(kernel: str, kernel_param: float | None) -> tuple[str, float]:
    """Validate a kernel name and threshold; ``None`` picks :data:`DEFAULT_KERNEL_PARAMS`.

    Raises
    ------
    ValueError
        Unknown kernel, or a threshold that is not a finite positive number.
    """
    name = str(kernel).lower()
    if name not in KERNELS:
        raise ValueError(f"unknown robust kernel {kernel!r}; choose one of {', '.join(KERNELS)}")
    k = DEFAULT_KERNEL_PARAMS[name] if kernel_param is None else float(kernel_param)
    if not (np.isfinite(k) and k > 0):
        raise ValueError(f"kernel_param must be a finite positive number, got {kernel_param!r}")
    return name, k


def _none(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return 0.5 * u * u, np.ones_like(u)  # ρ = u²/2, w = 1


def _huber(k: float) -> tuple[KernelFn, Fn, Fn]:
    def rho(u: np.ndarray) -> np.ndarray:
        a = np.abs(u)
        c = np.minimum(a, k)  # c = min(|u|, k) gives both branches of ρ at once
        return c * (a - 0.5 * c)  # ρ = c(|u| − c/2)

    def w(u: np.ndarray) -> np.ndarray:
        return k / np.maximum(np.abs(u), k)  # w = min(1, k/|u|)

    return (lambda u: (rho(u), w(u))), rho, w


def _cauchy(k: float) -> tuple[KernelFn, Fn, Fn]:
    k2 = k * k

    def rho(u: np.ndarray) -> np.ndarray:
        return (0.5 * k2) * np.log1p(u * u / k2)  # ρ = k²/2 log(1 + u²/k²)

    def w(u: np.ndarray) -> np.ndarray:
        return k2 / (k2 + u * u)  # w = k²/(k² + u²)

    return (lambda u: (rho(u), w(u))), rho, w


def _tukey(k: float) -> tuple[KernelFn, Fn, Fn]:
    k2 = k * k

    def rho(u: np.ndarray) -> np.ndarray:
        s = 1.0 - np.minimum(u * u / k2, 1.0)  # s = 1 − u²/k² inside, 0 outside
        return (k2 / 6.0) * (1.0 - s * s * s)  # ρ = k²/6 (1 − s³)

    def w(u: np.ndarray) -> np.ndarray:
        s = 1.0 - np.minimum(u * u / k2, 1.0)
        return s * s  # w = (1 − u²/k²)² inside, 0 outside

    return (lambda u: (rho(u), w(u))), rho, w


def _geman_mcclure(k: float) -> tuple[KernelFn, Fn, Fn]:
    k2 = k * k

    def rho(u: np.ndarray) -> np.ndarray:
        u2 = u * u
        return (0.5 * k2) * u2 / (k2 + u2)  # ρ = k²u²/(2(k² + u²))

    def w(u: np.ndarray) -> np.ndarray:
        g = k2 / (k2 + u * u)
        return g * g  # w = k⁴/(k² + u²)²

    return (lambda u: (rho(u), w(u))), rho, w


_FACTORIES = {"huber": _huber, "cauchy": _cauchy, "tukey": _tukey, "geman_mcclure": _geman_mcclure}


def kernel_split(kernel: str, kernel_param: float | None = None) -> tuple[Fn, Fn]:
    """Separate vectorised ``ρ(u)`` and ``w(u)`` of a kernel (each does only its own arithmetic).

    Returns
    -------
    (rho, weight) : two callables ``f(u) -> array`` of ``u``'s shape.
    """
    name, k = resolve_kernel(kernel, kernel_param)
    if name == "none":
        return (lambda u: 0.5 * u * u), np.ones_like
    _, r, w = _FACTORIES[name](k)
    return r, w


def kernel_functions(kernel: str, kernel_param: float | None = None) -> KernelFn:
    """The vectorised ``u ↦ (ρ(u), w(u))`` of a kernel, thresholds bound at construction.

    Parameters
    ----------
    kernel : {'none', 'huber', 'cauchy', 'tukey', 'geman_mcclure'}
    kernel_param : float or None
        Threshold ``k`` in units of σ (ignored for ``'none'``).

    Returns
    -------
    callable
        ``f(u) -> (rho, w)``, both arrays of ``u``'s shape.
    """
    name, k = resolve_kernel(kernel, kernel_param)
    if name == "none":
        return _none
    return _FACTORIES[name](k)[0]


def rho(u: np.ndarray, kernel: str, kernel_param: float | None = None) -> np.ndarray:
    """Robust loss ``ρ(u)`` of whitened residuals ``u`` (any shape)."""
    return kernel_functions(kernel, kernel_param)(np.asarray(u, dtype=float))[0]


def weight(u: np.ndarray, kernel: str, kernel_param: float | None = None) -> np.ndarray:
    """IRLS weight ``w(u) = ρ'(u)/u`` of whitened residuals ``u`` (any shape), in ``[0, 1]``."""
    return kernel_functions(kernel, kernel_param)(np.asarray(u, dtype=float))[1]


def curvature(u: np.ndarray, kernel: str, kernel_param: float | None = None) -> np.ndarray:
    """Second derivative ``ρ″(u)`` of the robust loss at whitened residuals ``u`` (any shape).

    Unlike the IRLS weight ``w = ρ'/u`` it is the loss's true curvature: the exact Hessian of
    ``Σ ρ(u_i)`` in the residuals. It can be negative (beyond the inflection point, for the
    redescending kernels); callers that need an information matrix clip it at 0.
    """
    name, k = resolve_kernel(kernel, kernel_param)
    u = np.asarray(u, dtype=float)
    if name == "none":
        return np.ones_like(u)
    u2 = u * u
    k2 = k * k
    if name == "huber":
        return (np.abs(u) <= k).astype(float)  # ρ″ = 1 inside, 0 outside
    if name == "cauchy":
        return k2 * (k2 - u2) / (k2 + u2) ** 2  # ρ″ = k²(k² − u²)/(k² + u²)²
    if name == "tukey":
        s = u2 / k2
        return np.where(s <= 1.0, (1.0 - s) * (1.0 - 5.0 * s), 0.0)  # ρ″ = (1 − s)(1 − 5s) inside
    return k2 * k2 * (k2 - 3.0 * u2) / (k2 + u2) ** 3  # geman_mcclure: ρ″ = k⁴(k² − 3u²)/(k² + u²)³


def gtsam_mestimator(kernel: str, kernel_param: float | None = None) -> gtsam.noiseModel.mEstimator.Base | None:
    """The matching GTSAM ``mEstimator`` (``None`` for ``'none'``)."""
    name, k = resolve_kernel(kernel, kernel_param)
    me = gtsam.noiseModel.mEstimator
    if name == "none":
        return None
    cls: Any = {"huber": me.Huber, "cauchy": me.Cauchy, "tukey": me.Tukey, "geman_mcclure": me.GemanMcClure}[name]
    return cls.Create(k)  # (each class has its own Create; the stubs' common base has none)


def robust_noise_model(sigma: float, kernel: str = "none", kernel_param: float | None = None) -> gtsam.noiseModel.Base:
    """GTSAM noise model of one scalar plane residual: ``Isotropic(1, σ)``, wrapped in ``Robust`` for a kernel.

    Parameters
    ----------
    sigma : float
        Standard deviation of the residual (m).
    """
    if not (np.isfinite(sigma) and sigma > 0):
        raise ValueError(f"sigma must be a finite positive number, got {sigma!r}")
    base = gtsam.noiseModel.Isotropic.Sigma(1, float(sigma))
    me = gtsam_mestimator(kernel, kernel_param)
    return base if me is None else gtsam.noiseModel.Robust.Create(me, base)
