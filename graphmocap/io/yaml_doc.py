"""YAML files with line numbers: every check names the file and the 1-based line of the bad value.

:class:`YamlDoc` loads one file with a safe loader that records the line of every mapping, key,
sequence and item (:class:`YMap`, :class:`YSeq`); its checks (``keys``, ``number``, ``vector``, ...)
raise :class:`~graphmocap.io.errors.TakeFormatError` ``file:line: message``, never a raw yaml
traceback. Unknown keys are errors (a typo in an optional key would otherwise be ignored silently).
:func:`to_plain` and :func:`dump_yaml` are the writing side.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any, NoReturn

import numpy as np
import yaml

from graphmocap.io.errors import TakeFormatError
from graphmocap.io.tum import FLOAT_RE

__all__ = ["YMap", "YSeq", "YamlDoc", "kind_of", "plain_yaml", "to_plain", "dump_yaml"]


class YMap(dict):
    """A YAML mapping that remembers its own line and the line of each key (1-based)."""

    line: int = 1
    lines: dict


class YSeq(list):
    """A YAML sequence that remembers its own line and the line of each item (1-based)."""

    line: int = 1
    lines: list


class _YamlIssue(Exception):
    def __init__(self, line: int, message: str) -> None:
        super().__init__(message)
        self.line = line
        self.message = message


class _LineLoader(getattr(yaml, "CSafeLoader", yaml.SafeLoader)):  # type: ignore[misc]
    """Safe YAML loader building :class:`YMap` / :class:`YSeq` with line numbers."""


def _construct_map(loader: Any, node: Any) -> YMap:
    loader.flatten_mapping(node)  # resolve "<<" merge keys
    out = YMap()
    out.line = node.start_mark.line + 1
    out.lines = {}
    for knode, vnode in node.value:
        key = loader.construct_object(knode, deep=True)
        kline = knode.start_mark.line + 1
        try:
            hash(key)
        except TypeError:
            raise _YamlIssue(kline, "a mapping key must be a plain value") from None
        if key in out:
            raise _YamlIssue(kline, f"duplicate key {key!r}")
        out[key] = loader.construct_object(vnode, deep=True)
        out.lines[key] = kline
    return out


def _construct_seq(loader: Any, node: Any) -> YSeq:
    out = YSeq(loader.construct_object(child, deep=True) for child in node.value)
    out.line = node.start_mark.line + 1
    out.lines = [child.start_mark.line + 1 for child in node.value]
    return out


_LineLoader.add_constructor("tag:yaml.org,2002:map", _construct_map)
_LineLoader.add_constructor("tag:yaml.org,2002:seq", _construct_seq)

_REQUIRED = object()


class YamlDoc:
    """One YAML file under validation; every check raises :class:`TakeFormatError` at the right line."""

    def __init__(self, path: Path, display: str) -> None:
        self.path = path
        self.display = display

    def fail(self, line: int | None, message: str) -> NoReturn:
        raise TakeFormatError(self.path, line, message, display=self.display) from None  # no chained yaml/OS traceback

    def load(self) -> YMap:
        try:
            raw = self.path.read_bytes()
        except FileNotFoundError:
            self.fail(None, "file not found")
        except OSError as exc:
            self.fail(None, f"cannot read file ({exc.strerror or exc})")
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            self.fail(raw[: exc.start].count(b"\n") + 1, "not UTF-8 text")
        try:
            doc = yaml.load(text, Loader=_LineLoader)  # noqa: S506 - a SafeLoader subclass
        except _YamlIssue as exc:
            self.fail(exc.line, exc.message)
        except yaml.MarkedYAMLError as exc:
            mark = exc.problem_mark or exc.context_mark
            what = exc.problem or exc.context or "syntax error"
            # libyaml marks the end of a file without a final newline one line past its last line
            line = None if mark is None else min(mark.line + 1, text.count("\n") + 1)
            self.fail(line, f"invalid YAML: {what}")
        except yaml.YAMLError as exc:
            pos = getattr(exc, "position", None)  # a ReaderError: a character YAML does not allow (NUL, ...)
            line = None if pos is None else text.count("\n", 0, pos) + 1
            what = str(exc).splitlines()[0] if str(exc).strip() else "syntax error"  # one line: no "in <string>"
            self.fail(line, f"invalid YAML: {what}")
        if doc is None:
            self.fail(None, "empty file")
        if not isinstance(doc, YMap):
            self.fail(1, f"expected a mapping at the top level, got {kind_of(doc)}")
        return doc

    # -- structure -------------------------------------------------------------------------------
    def keys(self, m: YMap, where: str, required: tuple[str, ...], optional: tuple[str, ...] = ()) -> None:
        allowed = set(required) | set(optional)
        for k in m:
            if k not in allowed:
                self.fail(m.lines[k], f"{where}unknown key {k!r} (allowed: {', '.join(required + optional)})")
        for k in required:
            if k not in m:
                self.fail(m.line, f"{where}missing key {k!r}")

    def mapping(self, m: YMap, key: str, where: str = "") -> YMap:
        v = m[key]
        if not isinstance(v, YMap):
            self.fail(m.lines[key], f"{where}{key} must be a mapping, got {kind_of(v)}")
        return v

    def sequence(self, m: YMap, key: str, where: str = "") -> YSeq:
        v = m[key]
        if not isinstance(v, YSeq):
            self.fail(m.lines[key], f"{where}{key} must be a list, got {kind_of(v)}")
        return v

    # -- scalars -----------------------------------------------------------------------------------
    def number(
        self,
        m: YMap,
        key: str,
        where: str = "",
        *,
        default: Any = _REQUIRED,
        positive: bool = False,
        nonneg: bool = False,
        allow_inf: bool = False,
    ) -> float:
        if key not in m:
            if default is _REQUIRED:
                self.fail(m.line, f"{where}missing key {key!r}")
            return default
        return self.as_number(
            m[key], m.lines[key], f"{where}{key}", positive=positive, nonneg=nonneg, allow_inf=allow_inf
        )

    def as_number(
        self, v: Any, line: int, what: str, *, positive: bool = False, nonneg: bool = False, allow_inf: bool = False
    ) -> float:
        if isinstance(v, str) and FLOAT_RE.match(v.encode("ascii", errors="replace")):
            x = float(v)  # PyYAML (YAML 1.1) reads "1e-3" as a string: accept numeric strings
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            x = float(v)
        else:
            self.fail(line, f"{what} must be a number, got {kind_of(v)}")
        if math.isnan(x) or (math.isinf(x) and not (allow_inf and x > 0)):
            self.fail(line, f"{what} must be finite, got {x}")
        if positive and not x > 0:
            self.fail(line, f"{what} must be > 0, got {x!r}")
        if nonneg and not x >= 0:
            self.fail(line, f"{what} must be >= 0, got {x!r}")
        return x

    def integer(
        self, m: YMap, key: str, where: str = "", *, default: Any = _REQUIRED, min_value: int | None = None
    ) -> int:
        if key not in m:
            if default is _REQUIRED:
                self.fail(m.line, f"{where}missing key {key!r}")
            return default
        return self.as_integer(m[key], m.lines[key], f"{where}{key}", min_value=min_value)

    def as_integer(self, v: Any, line: int, what: str, *, min_value: int | None = None) -> int:
        if not isinstance(v, int) or isinstance(v, bool):
            self.fail(line, f"{what} must be an integer, got {kind_of(v)}")
        if min_value is not None and v < min_value:
            self.fail(line, f"{what} must be >= {min_value}, got {v}")
        if abs(v) >= 2**63:
            self.fail(line, f"{what} is out of range")
        return int(v)

    def vector(self, m: YMap, key: str, n: int, where: str = "") -> np.ndarray:
        v = m[key]
        line = m.lines[key]
        if not isinstance(v, YSeq) or len(v) != n:
            self.fail(line, f"{where}{key} must be a list of {n} numbers, got {kind_of(v)}")
        return np.array([self.as_number(x, v.lines[i], f"{where}{key}[{i}]") for i, x in enumerate(v)], dtype=float)


def kind_of(v: Any) -> str:
    """A value described for an error message (``a list of 3``, ``the text 'x'``, ...)."""
    if isinstance(v, YSeq):
        return f"a list of {len(v)}"
    if isinstance(v, YMap):
        return "a mapping"
    if v is None:
        return "nothing (null)"
    if isinstance(v, str):
        return f"the text {v!r}" if len(v) <= 40 else "a text"
    return f"{type(v).__name__} {v!r}"


def plain_yaml(v: Any) -> Any:
    """YMap/YSeq → dict/list, recursively."""
    if isinstance(v, dict):
        return {k: plain_yaml(x) for k, x in v.items()}
    if isinstance(v, list):
        return [plain_yaml(x) for x in v]
    return v


class _Skip:
    pass


def to_plain(obj: Any, *, json_safe: bool = False) -> Any:
    """Convert ``obj`` into plain Python data for YAML (or strict JSON with ``json_safe``).

    numpy arrays become lists, numpy scalars Python scalars, tuples lists, paths strings. Entries that
    cannot be represented are dropped (they are returned as an internal marker at the top level, which
    callers treat as "nothing"). With ``json_safe`` mapping keys become strings and non-finite floats
    ``None`` (strict JSON has no NaN).
    """
    if isinstance(obj, Mapping):
        out = {}
        for k, v in obj.items():
            pk = to_plain(k, json_safe=False)
            if isinstance(pk, _Skip) or isinstance(pk, (list, dict)):
                continue
            if json_safe and not isinstance(pk, str):
                pk = str(pk)
            pv = to_plain(v, json_safe=json_safe)
            if not isinstance(pv, _Skip):
                out[pk] = pv
        return out
    if isinstance(obj, np.ndarray):
        return to_plain(obj.tolist(), json_safe=json_safe)
    if isinstance(obj, (list, tuple)):
        items = [to_plain(v, json_safe=json_safe) for v in obj]
        return [v for v in items if not isinstance(v, _Skip)]
    if isinstance(obj, np.generic):
        return to_plain(obj.item(), json_safe=json_safe)
    if isinstance(obj, bool) or obj is None or isinstance(obj, str):
        return obj
    if isinstance(obj, int):
        return int(obj)
    if isinstance(obj, float):
        x = float(obj)
        return None if (json_safe and not math.isfinite(x)) else x
    if isinstance(obj, Path):
        return str(obj)
    return _Skip()


def dump_yaml(doc: dict, path: Path) -> None:
    """Write ``doc`` (plain data, see :func:`to_plain`) as block-style UTF-8 YAML, keys in insertion order."""
    text = yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, allow_unicode=True, width=1000)
    path.write_text(text, encoding="utf-8")
