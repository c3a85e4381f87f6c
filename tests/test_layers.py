"""The one-way import rule (docs/architecture.md), checked on the source: every import statement of every
module, including the lazy ones inside functions, parsed with ``ast``.

Pure math (factors, core, perframe, baseline, engine, sim) imports no file I/O, argparse or matplotlib and
nothing above it; io and plots sit above the pure layers, tools / live / study above those, cli on top.
"""

from __future__ import annotations

import ast
import keyword
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

PURE = {"factors", "core", "perframe", "baseline", "engine", "sim"}
#: graphmocap packages each package may import (besides itself); ``configs`` is the shipped data
ALLOWED = {
    "factors": set(),
    "core": set(),
    "perframe": {"core"},
    "sim": {"core"},
    "baseline": {"core", "perframe"},
    "engine": {"core", "perframe", "factors"},
    "io": PURE | {"configs"},
    "plots": PURE | {"io", "configs"},
    "tools": PURE | {"io", "plots", "configs"},
    "live": PURE | {"io", "tools", "configs"},
    "study": PURE | {"io", "plots", "tools", "live", "configs"},
    "cli": PURE | {"io", "plots", "tools", "live", "study", "configs"},
}
#: modules the pure layers must not import: file I/O, command lines, drawing, networking
PURE_FORBIDDEN = {
    "argparse",
    "matplotlib",
    "yaml",
    "ezc3d",
    "pathlib",
    "os",
    "io",
    "json",
    "csv",
    "shutil",
    "tempfile",
    "pickle",
    "subprocess",
    "socket",
    "pylsl",
    "dask",
    "distributed",
}


def layer_of(path: Path) -> str:
    """Package of a source file: ``factors`` for the top-level folder, else ``graphmocap/<package>/...``."""
    rel = path.relative_to(ROOT).parts
    if rel[0] == "factors":
        return "factors"
    return rel[1] if len(rel) > 2 else "graphmocap"


def imports_of(source: str) -> list[tuple[int, str]]:
    """(line, module) of every absolute import in ``source``, also inside functions."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.lineno, node.module))
    return out


def violations(layer: str, source: str, name: str = "<source>") -> list[str]:
    """Every import of ``source`` (a module of package ``layer``) that breaks the rule, as ``name:line: ...``."""
    out = []
    if layer not in ALLOWED:
        return [f"{name}: package {layer!r} has no place in the layer table of tests/test_layers.py"]
    for line, mod in imports_of(source):
        top = mod.split(".")[0]
        if top == "factors":
            out.append(f"{name}:{line}: bare 'factors' import ({mod}); the package is graphmocap.factors")
        elif top == "graphmocap" and "." in mod:
            target = mod.split(".")[1]
            if target != layer and target not in ALLOWED[layer]:
                out.append(f"{name}:{line}: {layer} must not import graphmocap.{target} ({mod})")
        elif layer in PURE and top in PURE_FORBIDDEN:
            out.append(f"{name}:{line}: pure layer {layer} must not import {mod}")
    if layer in PURE:
        for node in ast.walk(ast.parse(source)):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "open":
                out.append(f"{name}:{node.lineno}: pure layer {layer} must not open files")
    return out


SOURCES = sorted([*ROOT.glob("graphmocap/*/**/*.py"), *ROOT.glob("factors/*.py")])


def test_every_package_is_checked():
    layers = {layer_of(p) for p in SOURCES}
    assert {"factors", "core", "perframe", "baseline", "engine", "sim", "io", "tools", "cli"} <= layers
    assert len(SOURCES) > 50


@pytest.mark.parametrize("layer", sorted(ALLOWED))
def test_imports_go_one_way(layer: str) -> None:
    bad = [
        v
        for p in SOURCES
        if layer_of(p) == layer
        for v in violations(layer, p.read_text(encoding="utf-8"), str(p.relative_to(ROOT)))
    ]
    assert not bad, "\n".join(bad)


def test_no_unknown_packages() -> None:
    unknown = sorted({layer_of(p) for p in SOURCES} - set(ALLOWED))
    assert not unknown, f"add {unknown} to the layer table (ALLOWED) and to docs/architecture.md"


def test_the_checker_catches_what_it_forbids() -> None:
    # the rule must be able to fail: each of these lines breaks it
    assert violations("engine", "import matplotlib.pyplot as plt\n")
    assert violations("sim", "def f():\n    from graphmocap.io.take_io import read_take\n")
    assert violations("core", "from graphmocap.engine.graph import pose3\n")
    assert violations("io", "from graphmocap.cli.common import CliError\n")
    assert violations("tools", "from factors import StackedPlaneFactor\n")
    assert violations("baseline", "x = open('f.txt').read()\n")
    assert violations("perframe", "import argparse\n")
    assert violations("newpackage", "import numpy\n")
    # and these are fine
    assert not violations("engine", "from graphmocap.factors import StackedPlaneFactor\nimport gtsam\n")
    assert not violations("cli", "import argparse\nfrom graphmocap.io.take_io import read_take\n")
    assert not violations("io", "from graphmocap.sim.scenario import synthetic_take\nimport yaml\n")


def test_one_cli_module_per_subcommand() -> None:
    """Every ``graphmocap/cli/<name>.py`` (besides main, common, progress) is one subcommand in SUBCOMMANDS."""
    from graphmocap.cli.main import SUBCOMMANDS, build_parser

    modules = {p.stem for p in (ROOT / "graphmocap" / "cli").glob("*.py")} - {"__init__", "main", "common", "progress"}
    assert {m.__name__.rsplit(".", 1)[1] for m in SUBCOMMANDS} == modules
    assert all(callable(getattr(m, "register", None)) for m in SUBCOMMANDS)
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    # each module registers the subcommand of its own name (``<keyword>_cmd.py`` for a Python keyword: import)
    assert set(sub.choices) == {
        m.removesuffix("_cmd") if keyword.iskeyword(m.removesuffix("_cmd")) else m for m in modules
    }
