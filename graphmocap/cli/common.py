"""What the subcommands share: the error they report, solver settings, method lists, the comparison run.

Every subcommand lives in its own module ``graphmocap/cli/<name>.py`` exposing ``register(sub)`` (adds
its sub-parser and sets ``func``) and ``run(args)``; :mod:`graphmocap.cli.main` builds the parser from
the tuple of those modules.
"""

from __future__ import annotations

import json
import sys

__all__ = ["CliError", "load_settings", "parse_methods", "run_compare", "emit_comparison"]


class CliError(Exception):
    """An error to report as one readable line (exit code 2)."""


def load_settings(path: str | None) -> dict:
    """Solver settings from a YAML file (``None``: the shipped ``configs/solvers/default.yaml``)."""
    from graphmocap.io.solver_config import load_solver_config

    return load_solver_config(path)


def parse_methods(text: str) -> list[str]:
    """``"baseline,fixed-lag"`` → ``["baseline", "fixed-lag"]``; unknown names are an error."""
    from graphmocap.tools.track import METHODS

    ms = [m.strip() for m in text.split(",") if m.strip()]
    bad = [m for m in ms if m not in METHODS]
    if bad or not ms:
        raise ValueError(f"unknown method(s) {', '.join(bad) or '(none)'}; choose from {', '.join(METHODS)}")
    return ms


def run_compare(take, methods, settings, lag, name, quiet, reference=None):
    """:func:`graphmocap.tools.compare.compare` with a progress bar on a terminal (none when ``quiet``)."""
    from graphmocap.cli.progress import progress_bar
    from graphmocap.tools.compare import compare

    total = take.n_frames * max(1, len(take.bodies)) * len(methods)
    with progress_bar(total, "compare", enabled=False if quiet else None) as bar:
        return compare(take, methods, settings, lag_s=lag, name=name, progress=lambda m, n: bar(n), reference=reference)


def emit_comparison(take, comp, as_json: bool, plot: str | None) -> None:
    """Print a comparison (table or JSON) and draw its figure when ``plot`` names a PNG."""
    from graphmocap.tools.report import comparison_table
    from graphmocap.tools.track import convergence_warnings

    for res in comp.results.values():
        for line in convergence_warnings(res):
            print(line, file=sys.stderr)
    if plot:
        from graphmocap.plots import plot_comparison

        plot_comparison(take, comp, plot)
    if as_json:
        print(json.dumps(comp.to_json(), allow_nan=True))
        return
    print(comparison_table(comp.to_json()))
    if plot:
        print(f"plot: {plot}")
