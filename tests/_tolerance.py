"""One tolerance check for every test that compares two implementations (GTSAM's ``assert_equal(tol)`` style).

Two implementations of the same formula (a numba kernel and its numpy reference, BLAS ``gemm`` and a
stacked ``matmul``, a compiled quaternion and Eigen's ``toQuaternion``) agree only to rounding: the
order of a sum, a fused multiply-add, the SIMD width of a loop all change the last bits, and they
differ between CPUs (AVX2 / AVX-512), OpenBLAS kernels (``OPENBLAS_CORETYPE``) and numba's target
(``NUMBA_CPU_NAME``). Such tests call :func:`assert_close` with a tolerance stated in the test, derived
from the computation (a few ulps times its condition, ``γ_n = n·u`` for an ``n``-term sum, ...).
Exact comparisons (``np.testing.assert_array_equal``) stay only where exact by definition: the same
code path twice, IEEE parsing/printing, file round trips, copies.

The tests that compare two implementations carry the ``crossimpl`` marker; ``.ci/run`` runs them a second
time under another numpy dispatch / OpenBLAS kernel / numba target (see ``CONTRIBUTING.md``).
"""

from __future__ import annotations

import numpy as np

__all__ = ["EPS", "assert_close", "ulp_distance"]

EPS = float(np.finfo(np.float64).eps)  # 2.22e-16: one ulp of 1.0 (the unit roundoff u is EPS / 2)


def _ordered(x: np.ndarray) -> np.ndarray:
    """uint64 keys of float64 values, monotonic in the value (−0.0 and +0.0 one apart): ulp counting."""
    x = np.asarray(x, np.float64)
    bits = np.ascontiguousarray(x).view(np.uint64).reshape(x.shape)
    sign = np.uint64(1 << 63)
    return np.where(bits & sign, ~bits, bits | sign)


def ulp_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Number of representable float64 values between ``a`` and ``b`` (elementwise, same shape; uint64).

    ``ulp_distance(x, np.nextafter(x, inf)) == 1``; ``+0.0`` and ``−0.0`` are 1 apart. Non-finite inputs
    give meaningless counts (callers handle them first).
    """
    ka, kb = _ordered(np.asarray(a, np.float64)), _ordered(np.asarray(b, np.float64))
    return np.where(ka >= kb, ka - kb, kb - ka)


def assert_close(
    actual,
    expected,
    *,
    ulps: int | None = None,
    rtol: float | None = None,
    atol=None,
    what: str = "",
    equal_nan: bool = True,
) -> None:
    """Assert that two float arrays agree elementwise within a stated tolerance.

    An element passes when it meets ANY of the given bounds: ``|a − e| ≤ atol``, ``|a − e| ≤ rtol·|e|``
    or ``ulp_distance(a, e) ≤ ulps``. At least one bound must be given (there is no default: the test
    states its tolerance). Non-finite values must match exactly: NaN where the other is NaN (with
    ``equal_nan``), ±inf where the other is the same inf.

    Parameters
    ----------
    actual, expected : array_like, the same shape (no broadcasting between them), converted to float64
        (integers up to 2**53 exactly)
    ulps : maximum distance in units in the last place
    rtol : maximum relative difference, relative to ``|expected|``
    atol : maximum absolute difference, a scalar or an array broadcastable to the shape (e.g. per row,
        in the arrays' unit)
    what : names the compared quantity in the failure message
    equal_nan : NaN equals NaN

    Raises
    ------
    AssertionError
        With the number of failing elements, the largest absolute, relative and ulp differences, and
        where each occurs (index, actual, expected).
    ValueError
        No tolerance given, a negative one, or the shapes differ.
    """
    if ulps is None and rtol is None and atol is None:
        raise ValueError("assert_close: state a tolerance (ulps=, rtol= or atol=)")
    a = np.asarray(actual, np.float64)
    e = np.asarray(expected, np.float64)
    label = f"{what}: " if what else ""
    if a.shape != e.shape:
        raise AssertionError(f"{label}shapes differ: actual {a.shape}, expected {e.shape}")
    for name, v in (("ulps", ulps), ("rtol", rtol), ("atol", atol)):
        if v is not None and np.any(np.asarray(v) < 0):
            raise ValueError(f"assert_close: {name} must be >= 0, got {v}")
    fa, fe = np.isfinite(a), np.isfinite(e)
    both = fa & fe
    # non-finite: the same inf, or NaN against NaN
    same_special = (a == e) | (np.isnan(a) & np.isnan(e) & equal_nan)
    bad = ~both & ~same_special
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        diff = np.where(both, np.abs(a - e), 0.0)  # |a − e|
        rel = np.where(both, diff / np.abs(e), 0.0)  # |a − e| / |e|
    rel = np.where(both & (diff == 0), 0.0, rel)
    dist = np.where(both, ulp_distance(np.where(both, a, 0.0), np.where(both, e, 0.0)), np.uint64(0))
    ok = np.zeros(a.shape, bool)
    if atol is not None:
        ok |= diff <= np.broadcast_to(np.asarray(atol, np.float64), a.shape)
    if rtol is not None:
        ok |= diff <= rtol * np.abs(e)
    if ulps is not None:
        ok |= dist <= np.uint64(ulps)
    bad |= both & ~ok
    if not bad.any():
        return
    n_bad, n = int(bad.sum()), a.size
    lines = [
        f"{label}{n_bad} of {n} elements differ beyond the tolerance (ulps={ulps}, rtol={rtol}, atol={_short(atol)})"
    ]

    def at(flat: int) -> str:
        idx = np.unravel_index(flat, a.shape) if a.ndim else ()
        return f"at {tuple(int(i) for i in idx)}: actual {float(a[idx])!r}, expected {float(e[idx])!r}"

    special = ~both & ~same_special
    if special.any():
        lines.append(f"  non-finite mismatch: {int(special.sum())}, first {at(int(np.flatnonzero(special)[0]))}")
    if both.any():
        lines.append(f"  max abs diff {diff.max():.3e} {at(int(np.argmax(diff)))}")
        lines.append(f"  max rel diff {rel.max():.3e} {at(int(np.argmax(rel)))}")
        lines.append(f"  max ulp diff {int(dist.max())} {at(int(np.argmax(dist)))}")
    raise AssertionError("\n".join(lines))


def _short(v) -> str:
    if v is None or np.ndim(v) == 0:
        return repr(v if v is None else float(v))
    arr = np.asarray(v, float)
    return f"array{arr.shape} in [{arr.min():.3g}, {arr.max():.3g}]"
