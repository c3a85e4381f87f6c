"""graphmocap: 6-DoF rigid-body tracking from one-dimensional (linear) cameras.

Layers (imports go one way, downwards; ``docs/architecture.md`` has the table):

* ``graphmocap.factors`` (the repository's top-level ``factors/`` folder), ``graphmocap.core``,
  ``graphmocap.perframe``, ``graphmocap.baseline``, ``graphmocap.engine`` and ``graphmocap.sim`` are
  pure math: numpy / gtsam / filterpy / numba only, no file I/O.
* ``graphmocap.io`` reads and writes takes, results and exports; ``graphmocap.plots`` draws.
* ``graphmocap.tools`` runs whole jobs (track, compare, sweep, bench) on top of those.
* ``graphmocap.cli`` is a thin argparse adapter over library calls.
"""

from pathlib import Path as _Path

__version__ = "0.2.0"  # the one source of the version: pyproject reads it, `graphmocap --version` prints it

# pyproject maps the checkout's top-level factors/ (and configs/) folders into this package. Run from a
# checkout (``python -m pytest`` puts the checkout, not site-packages, first on the import path) the
# same folders are found through this package's search path; an installed wheel holds them inside.
_checkout = _Path(__file__).resolve().parent.parent
if (_checkout / "pyproject.toml").is_file() and (_checkout / "factors" / "__init__.py").is_file():
    __path__.append(str(_checkout))
