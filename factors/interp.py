"""Point-on-plane factors at times between two estimated states, through GTSAM's WNOA interpolation.

Sequentially strobed markers are seen at slightly different times inside one frame. Instead of a
pose variable per time, the pose at time ``τ`` is the WNOA (white-noise-on-acceleration) Gaussian-
process interpolation of the two bordering states ``(T_a, ϖ_a, t_a)`` and ``(T_b, ϖ_b, t_b)``
(``ϖ`` the body-frame twist ``[ω, v]``, the ``Vector6`` velocity of ``gtsam.WnoaMotionFactorPose3``).

``gtsam.WnoaInterpFactorPose3(inner, estimated_states, interp_states, q_psd_diag, fixed_noise_model,
precomp_interp_mats)`` does exactly that for any *inner* ``NoiseModelFactor`` written on the
interpolated pose keys: it interpolates, evaluates the inner factor, and chains the inner Jacobians
through the interpolation onto the four border keys ``T_a, ϖ_a, T_b, ϖ_b``. Two constraints decide
how the inner factor must look:

* its noise model must be a ``noiseModel.Gaussian`` (the wrapper casts it to one and dereferences it;
  a ``noiseModel.Robust`` inner factor crashes the process) — the stacked factor's ``Unit(N)`` with
  the kernel computed inside is fine;
* ``fixed_noise_model=True`` is required: with ``False`` the wrapper evaluates the inner factor *with*
  Jacobians for ``error()`` too (so it would see the IRLS residual ``sqrt(w)·u`` instead of the
  robust loss) and adds ``G Σ_τ Gᵀ`` built from the reweighted Jacobians to the noise.

The interpolated-pose keys only exist inside the wrapper (the wrapper's ``keys()`` are the border
keys, in no particular order), so they never enter the ``Values`` and may be reused between factors;
they only must differ from the border keys of the same factor.

Notes measured on gtsam 4.3.0: the wrapper's Jacobians w.r.t. the border *poses* are GTSAM's
approximation (relative error ∝ |motion over the interval|², ~1e-6 for ~0.5 rad/s over 10 ms; exact
w.r.t. the velocities) — harmless for Gauss–Newton, but do not expect them to match finite
differences to 1e-9. The wrapped factor works in ``ISAM2``, ``IncrementalFixedLagSmoother`` and
``BatchFixedLagSmoother``.
"""

from __future__ import annotations

import gtsam
import numpy as np

from graphmocap.factors.stacked import MultiPoseStackedPlaneFactor, StackedPlaneFactor

__all__ = ["InterpolatedPlaneFactor", "DEFAULT_INTERP_SYMBOLS"]

# Symbol characters (ASCII, so key formatters can print them) of the wrapper-internal keys of the
# interpolated poses / velocities.
DEFAULT_INTERP_SYMBOLS = ("@", "#")


def InterpolatedPlaneFactor(  # noqa: N802 - named like a GTSAM factor
    state_a: gtsam.StateData,
    state_b: gtsam.StateData,
    times: np.ndarray | float,
    normals: np.ndarray,
    offsets: np.ndarray,
    points_body: np.ndarray,
    sigmas: np.ndarray | float,
    kernel: str = "none",
    kernel_param: float | None = None,
    q_psd_diag: np.ndarray | None = None,
    *,
    time_tol: float = 1e-9,
    interp_symbols: tuple[str, str] = DEFAULT_INTERP_SYMBOLS,
) -> gtsam.NonlinearFactor:
    """Stacked robust plane factor whose planes were measured at times in ``[t_a, t_b]``.

    Planes whose time is within ``time_tol`` of ``t_a`` (``t_b``) sit directly on ``state_a.pose``
    (``state_b.pose``); every other distinct time ``τ`` gets one WNOA-interpolated pose. When no
    plane needs interpolation the plain :func:`~graphmocap.factors.stacked.StackedPlaneFactor` (or a
    two-key :func:`~graphmocap.factors.stacked.MultiPoseStackedPlaneFactor`) is returned.

    Parameters
    ----------
    state_a, state_b : gtsam.StateData
        Bordering estimated states (pose key, velocity key, time in s), ``t_a < t_b``.
    times : (N,) or scalar, time of each plane (s), ``t_a ≤ τ ≤ t_b``.
    normals, offsets, points_body, sigmas, kernel, kernel_param
        As :func:`~graphmocap.factors.stacked.StackedPlaneFactor`.
    q_psd_diag : (6,) WNOA power spectral density, order ``[ω, v]``
        ((rad/s²)²/Hz, (m/s²)²/Hz); the same as the graph's ``WnoaMotionFactorPose3``. Required
        when a plane needs interpolation.
    time_tol : float
        Times closer than this (s) to a border count as the border's time.
    interp_symbols : (str, str)
        Symbol characters of the wrapper-internal pose and velocity keys.

    Returns
    -------
    gtsam.NonlinearFactor
        ``gtsam.WnoaInterpFactorPose3`` (``fixed_noise_model=True``) on the keys
        ``T_a, ϖ_a, T_b, ϖ_b``, or a ``gtsam.CustomFactor`` on the pose key(s) when no plane needs
        interpolation. ``error()`` is ``Σ ρ(u_i)`` at the (interpolated) poses either way.
    """
    t_a, t_b = float(state_a.time), float(state_b.time)
    if not t_b > t_a:
        raise ValueError(f"state_b.time ({t_b}) must be after state_a.time ({t_a})")
    n_planes = np.atleast_2d(np.asarray(normals, dtype=float)).shape[0]
    tau = np.broadcast_to(np.asarray(times, dtype=float), (n_planes,))
    if not np.isfinite(tau).all() or tau.min(initial=t_a) < t_a - time_tol or tau.max(initial=t_b) > t_b + time_tol:
        raise ValueError(f"plane times must lie in [{t_a}, {t_b}] (state_a.time, state_b.time)")
    at_a = np.abs(tau - t_a) <= time_tol
    at_b = ~at_a & (np.abs(tau - t_b) <= time_tol)
    inside = ~(at_a | at_b)

    keys: list[int] = []
    pose_index = np.empty(n_planes, dtype=np.int64)
    for mask, key in ((at_a, state_a.pose), (at_b, state_b.pose)):
        if mask.any():
            pose_index[mask] = len(keys)
            keys.append(int(key))
    slot_times, slot_of = np.unique(tau[inside], return_inverse=True)
    pose_index[inside] = len(keys) + slot_of
    interp_states = set()
    border_keys = {int(state_a.pose), int(state_a.velocity), int(state_b.pose), int(state_b.velocity)}
    for j, t_j in enumerate(slot_times):
        kp, kv = gtsam.symbol(interp_symbols[0], j), gtsam.symbol(interp_symbols[1], j)
        if kp in border_keys or kv in border_keys:
            raise ValueError("interp_symbols collide with the border keys; choose other characters")
        interp_states.add(gtsam.StateData(kp, kv, float(t_j)))
        keys.append(kp)

    if len(slot_times) == 0 and len(keys) == 1:
        return StackedPlaneFactor(keys[0], normals, offsets, points_body, sigmas, kernel, kernel_param)
    inner = MultiPoseStackedPlaneFactor(keys, pose_index, normals, offsets, points_body, sigmas, kernel, kernel_param)
    if len(slot_times) == 0:
        return inner
    if q_psd_diag is None:
        raise ValueError("q_psd_diag is required when planes need interpolation")
    q = np.asarray(q_psd_diag, dtype=float).reshape(-1)
    if q.shape != (6,) or not (np.isfinite(q).all() and (q > 0).all()):
        raise ValueError("q_psd_diag must be 6 finite positive numbers")
    # fixed_noise_model=True: the inner factor's robust loss / IRLS split needs it (module docstring).
    return gtsam.WnoaInterpFactorPose3(inner, {state_a, state_b}, interp_states, q, True)
