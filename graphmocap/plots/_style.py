"""Shared look of the figures: resolution and one colour per method."""

from __future__ import annotations

__all__ = ["DPI", "method_color"]

#: Default resolution of the PNGs (dots per inch).
DPI = 120

_COLORS = {
    "baseline": "tab:blue",
    "fixed-lag": "tab:orange",
    "fixed-lag-realtime": "tab:purple",
    "batch": "tab:green",
}
_OTHERS = ("tab:red", "tab:brown", "tab:pink", "tab:gray", "tab:olive", "tab:cyan")


def method_color(method: str) -> str:
    """A fixed colour per method name (the same in every figure)."""
    if method in _COLORS:
        return _COLORS[method]
    return _OTHERS[sum(map(ord, method)) % len(_OTHERS)]  # stable across runs (unlike hash())
