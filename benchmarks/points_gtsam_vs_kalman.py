"""The marker batch smoother's linear solve: GTSAM linear factor graph vs the Kalman/RTS kernels, same model.

    python benchmarks/points_gtsam_vs_kalman.py [--frames 3000] [--planes 4] [--repeat 3]

One marker, ``--frames`` nodes 1/300 s apart, ``--planes`` random planes per node (σ = 0.1 mm), WNOA q = 1:
(a) GTSAM: ``GaussianFactorGraph`` of ``JacobianFactor`` s (:mod:`graphmocap.factors.wnoa_r3`), ``optimize()``
(the exact solution of the linear model), with and without the per-node marginal covariances
(``GaussianFactorGraph.marginal`` is not wrapped, so ``gtsam.Marginals`` on the equivalent nonlinear graph);
(b) the Kalman filter + RTS smoother of :mod:`graphmocap.points._kernels` (means and covariances).
Prints seconds per solve and the largest difference of the means (m).
"""

from __future__ import annotations

import argparse
import time

import gtsam
import numpy as np

from graphmocap.factors.wnoa_r3 import PlaneR3Factor, WnoaR3Factor, plane_r3_jacobian_factor, wnoa_r3_jacobian_factor
from graphmocap.points import _kernels as K


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=3000)
    ap.add_argument("--planes", type=int, default=4)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    J, m = args.frames, args.planes
    t = np.arange(J) / 300.0
    node = np.repeat(np.arange(J), m)
    n = rng.normal(size=(J * m, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    p_true = np.stack([np.sin(t), np.cos(t), 0.5 * t], 1)
    d = np.einsum("ij,ij->i", n, p_true[node]) + 1e-4 * rng.standard_normal(J * m)
    s = np.full(J * m, 1e-4)
    start = np.searchsorted(node, np.arange(J + 1)).astype(np.int64)
    q = 1.0
    x0 = np.zeros(6)
    P0 = np.diag([1.0] * 3 + [25.0] * 3)
    W0 = np.linalg.cholesky(np.linalg.inv(P0)).T

    def kalman():
        w = np.ones(J * m)
        xp, Pp, xf, Pf = K.forward_filter(t, start, n, d, s, w, q, x0, P0, K.K_NONE, 3.0, 0, 0.0, 0.0, 0.0)
        return K.rts(xp, Pp, xf, Pf, K.rts_gains(t, q, Pp, Pf))

    def gtsam_linear():
        g = gtsam.GaussianFactorGraph()
        g.add(gtsam.JacobianFactor(0, W0, W0 @ x0, gtsam.noiseModel.Unit.Create(6)))
        for j in range(J - 1):
            g.add(wnoa_r3_jacobian_factor(j, j + 1, t[j + 1] - t[j], q))
        for i in range(J * m):
            g.add(plane_r3_jacobian_factor(int(node[i]), n[i], d[i], s[i]))
        sol = g.optimize()
        return np.stack([sol.at(j) for j in range(J)])

    def gtsam_marginals():
        g = gtsam.NonlinearFactorGraph()
        g.add(gtsam.PriorFactorVector(0, x0, gtsam.noiseModel.Gaussian.Covariance(P0)))
        for j in range(J - 1):
            g.add(WnoaR3Factor(j, j + 1, t[j + 1] - t[j], q))
        for i in range(J * m):
            g.add(PlaneR3Factor(int(node[i]), n[i], d[i], gtsam.noiseModel.Isotropic.Sigma(1, s[i])))
        v = gtsam.Values()
        for j in range(J):
            v.insert(j, np.zeros(6))
        res = gtsam.GaussNewtonOptimizer(g, v).optimize()
        mg = gtsam.Marginals(g, res)
        return [mg.marginalCovariance(j) for j in range(J)]

    kalman()  # load / compile the kernels
    rows = {}
    for name, fn in (
        ("kalman_rts (means + covariances)", kalman),
        ("gtsam GaussianFactorGraph.optimize (means)", gtsam_linear),
    ):
        ts = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            out = fn()
            ts.append(time.perf_counter() - t0)
        rows[name] = (min(ts), out)
    t0 = time.perf_counter()
    gtsam_marginals()
    t_marg = time.perf_counter() - t0
    xs = rows["kalman_rts (means + covariances)"][1][0]
    xg = rows["gtsam GaussianFactorGraph.optimize (means)"][1]
    print(f"{J} nodes x {m} planes, best of {args.repeat}:")
    for name, (sec, _) in rows.items():
        print(f"  {name:<48} {sec * 1e3:9.1f} ms  ({J / sec:,.0f} nodes/s)")
    print(f"  {'gtsam nonlinear graph + Marginals (covariances)':<48} {t_marg * 1e3:9.1f} ms  (once)")
    print(f"  max |mean difference| = {np.max(np.abs(xs - xg)):.3g} (m, m/s)")


if __name__ == "__main__":
    main()
