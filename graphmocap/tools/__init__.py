"""Library-level jobs behind the CLI (track, evaluate, compare, bench, sweep, info).

Each returns a plain result object; the CLI only parses arguments and prints. Pure: takes and results
in, results out (file I/O stays in :mod:`graphmocap.io`).
"""
