"""The one Cholesky against the one it replaced in the fixed-lag covariance mirror, side by side (a benchmark).

``perframe.kernels.cholesky_lower`` (general n, one division per entry, upper triangle zeroed) now serves the
per-frame start and ``engine/fixed_lag/information.py``; the mirror had its own 12×12 routine (``fastmath``,
one reciprocal per column), kept here as the reference. Both factor the same 12×12 information matrices in a
compiled loop; each runs ``--repeats`` times, interleaved, and the minimum time per factorisation is reported
(the host is shared: noise only adds time). The mirror factors a few 12×12 matrices per body-frame.

    python benchmarks/bench_shared_kernels.py --matrices 2000 --loops 50 --repeats 5
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from numba import njit

from graphmocap.perframe.kernels import cholesky_lower

_S = 12


@njit(cache=True, fastmath=True)
def _cholesky12(A, L):
    """The mirror's former routine (engine/information.py before the layout work), verbatim."""
    for j in range(_S):
        s = A[j, j]
        for m in range(j):
            s -= L[j, m] * L[j, m]
        if s <= 0.0:
            return False
        d = np.sqrt(s)
        L[j, j] = d
        inv = 1.0 / d
        for i in range(j + 1, _S):
            s = A[i, j]
            for m in range(j):
                s -= L[i, m] * L[j, m]
            L[i, j] = s * inv
    return True


@njit(cache=True)
def _loop_new(A, L, loops):
    n = 0
    for _ in range(loops):
        for i in range(A.shape[0]):
            n += cholesky_lower(A[i], L)
    return n


@njit(cache=True)
def _loop_old(A, L, loops):
    n = 0
    for _ in range(loops):
        for i in range(A.shape[0]):
            n += _cholesky12(A[i], L)
    return n


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--matrices", type=int, default=2000)
    ap.add_argument("--loops", type=int, default=50)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(1)
    G = rng.normal(size=(args.matrices, _S, 2 * _S))
    A = np.ascontiguousarray(G @ G.transpose(0, 2, 1))  # SPD information-like matrices
    L = np.zeros((_S, _S))
    _loop_new(A[:2], L, 1), _loop_old(A[:2], L, 1)  # compile (cached)
    best = {"cholesky_lower": np.inf, "former_cholesky12": np.inf}
    for _ in range(args.repeats):
        for name, fn in (("cholesky_lower", _loop_new), ("former_cholesky12", _loop_old)):
            t = time.perf_counter()
            fn(A, L, args.loops)
            best[name] = min(best[name], (time.perf_counter() - t) / (args.matrices * args.loops))
    out = {k + "_ns": v * 1e9 for k, v in best.items()}
    out["ratio_new_to_old"] = best["cholesky_lower"] / best["former_cholesky12"]
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
