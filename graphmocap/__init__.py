"""graphmocap: 6-DoF rigid-body tracking from one-dimensional (linear) cameras.

Layers (imports go one way, downwards):

* ``graphmocap.core``, ``graphmocap.baseline``, ``graphmocap.engine``, ``graphmocap.sim`` and the
  top-level ``factors`` package are pure math: numpy / gtsam / filterpy only, no file I/O.
* ``graphmocap.io`` reads and writes takes, results and exports; ``graphmocap.plots`` draws.
* ``graphmocap.cli`` is a thin argparse adapter over library calls.
"""

__version__ = "0.1.0"
