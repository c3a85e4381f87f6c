"""Errors raised by the file readers of :mod:`graphmocap.io`."""

from __future__ import annotations

from pathlib import Path

__all__ = ["TakeFormatError"]


class TakeFormatError(ValueError):
    """A take or result file is malformed.

    Every reader in :mod:`graphmocap.io` reports the first problem it finds as one of these, never as a
    raw numpy / yaml / OS traceback.

    Attributes
    ----------
    path : Path
        The offending file.
    line : int or None
        1-based line number in ``path``, or None when the problem is not tied to one line (missing file,
        empty file, a file that should not be there).
    message : str
        What is wrong, in words.
    display : str
        How the file is named in ``str(error)``: the path relative to the take folder when the file is
        part of a take (``observations.csv``, ``truth/wand.tum``), else the path as given.

    ``str(error)`` reads ``"<display>:<line>: <message>"``, e.g. ``observations.csv:17: unknown camera 9``.
    """

    def __init__(self, path: str | Path, line: int | None, message: str, *, display: str | None = None) -> None:
        self.path = Path(path)
        self.line = None if line is None else int(line)
        self.message = str(message)
        self.display = str(path) if display is None else str(display)
        super().__init__(str(self))

    def __str__(self) -> str:
        where = self.display if self.line is None else f"{self.display}:{self.line}"
        return f"{where}: {self.message}"

    def __reduce__(self):  # keep the keyword-only argument through pickling (multiprocessing)
        return (_rebuild, (self.path, self.line, self.message, self.display))


def _rebuild(path: Path, line: int | None, message: str, display: str) -> TakeFormatError:
    return TakeFormatError(path, line, message, display=display)
