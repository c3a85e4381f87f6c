"""The batch smoother: the whole take in one factor graph per body (pure: gtsam + numpy + numba).

* :mod:`~graphmocap.engine.batch.output` — whole-take passes over a solution: output, prior conflicts,
  whitened residuals, marginals;
* :mod:`~graphmocap.engine.batch.strobe_start` — starts of strobed frames on their own timing;
* :mod:`~graphmocap.engine.batch.problem` — the graph (:func:`build_batch_problem`), its optimisers, the
  graduated and prior-loosening stages, one body's solve (:func:`solve_body`);
* :mod:`~graphmocap.engine.batch.snooping` — the final stage: data snooping, least squares on the accepted planes;
* :mod:`~graphmocap.engine.batch.solve` — :func:`track_batch`, every body of a take through the stages.

Each module imports only those above it in this list (and the shared ``engine`` modules).
"""

from graphmocap.engine.batch.output import batch_marginals, record_frames
from graphmocap.engine.batch.strobe_start import strobe_corrected

from graphmocap.engine.batch.problem import (  # isort: skip
    CONVERGED_CHI2,
    BatchProblem,
    BodySolve,
    build_batch_problem,
    gauss_newton,
    gauss_newton_run,
    graduates,
    gtsam_optimize,
    prior_conflicts,
    solve_body,
    solve_graduated,
    solve_problem,
)
from graphmocap.engine.batch.snooping import snooping_threshold, solve_snooped  # isort: skip
from graphmocap.engine.batch.solve import track_batch  # isort: skip

__all__ = [
    "CONVERGED_CHI2",
    "BatchProblem",
    "BodySolve",
    "batch_marginals",
    "build_batch_problem",
    "gauss_newton",
    "gauss_newton_run",
    "graduates",
    "gtsam_optimize",
    "prior_conflicts",
    "record_frames",
    "snooping_threshold",
    "solve_body",
    "solve_graduated",
    "solve_problem",
    "solve_snooped",
    "strobe_corrected",
    "track_batch",
]
