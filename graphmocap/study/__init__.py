"""Whole studies: every take of a folder tracked in parallel on Dask (``graphmocap study``).

* :mod:`~graphmocap.study.discover` finds the take folders;
* :mod:`~graphmocap.study.tasks` holds what the workers run (one task per take and body);
* :mod:`~graphmocap.study.assemble` puts per-body runs back into one take's result;
* :mod:`~graphmocap.study.manifest` decides what is up to date and writes atomically;
* :mod:`~graphmocap.study.summary` writes ``summary.csv`` / ``summary.json``;
* :mod:`~graphmocap.study.cluster` starts or connects to the Dask cluster;
* :mod:`~graphmocap.study.runner` ties them together: :func:`run_study`.
"""

from graphmocap.study.discover import discover_takes
from graphmocap.study.runner import StudyProgress, StudyReport, run_study

__all__ = ["run_study", "discover_takes", "StudyProgress", "StudyReport"]
