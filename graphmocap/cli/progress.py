"""A dependency-free progress bar on stderr, shown only on a terminal."""

from __future__ import annotations

import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["progress_bar"]


class _Bar:
    def __init__(self, total: int, label: str, stream) -> None:
        self.total = max(int(total), 1)
        self.label = label
        self.stream = stream
        self.done = 0
        self.t0 = time.perf_counter()
        self._last = 0.0

    def __call__(self, n: int = 1) -> None:
        self.done += n
        now = time.perf_counter()
        if now - self._last >= 0.1 or self.done >= self.total:
            self._last = now
            frac = min(self.done / self.total, 1.0)
            rate = self.done / max(now - self.t0, 1e-9)
            eta = (self.total - self.done) / rate if rate > 0 else 0.0
            filled = int(30 * frac)
            self.stream.write(
                f"\r{self.label:<12} [{'#' * filled}{'.' * (30 - filled)}] {100 * frac:5.1f}% "
                f"{rate:,.0f}/s eta {eta:5.1f}s"
            )
            self.stream.flush()

    def close(self) -> None:
        self.stream.write("\r" + " " * 80 + "\r")
        self.stream.flush()


def _noop(n: int = 1) -> None:
    return None


@contextmanager
def progress_bar(total: int, label: str, enabled: bool | None = None, stream=None) -> Iterator:
    """Yield a callable ``bar(n)`` advancing by ``n``; a no-op unless ``stream`` is a terminal.

    Parameters
    ----------
    total : int, expected number of steps
    label : str
    enabled : force on/off; default: on when ``stream`` (stderr) is a TTY
    """
    stream = stream or sys.stderr
    if enabled is None:
        enabled = hasattr(stream, "isatty") and stream.isatty()
    if not enabled:
        yield _noop
        return
    bar = _Bar(total, label, stream)
    try:
        yield bar
    finally:
        bar.close()
