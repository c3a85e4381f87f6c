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

PURE = {"factors", "core", "perframe", "baseline", "engine", "sim", "points", "calib"}
#: graphmocap packages each package may import (besides itself); ``configs`` is the shipped data
ALLOWED = {
    "factors": set(),
    "core": set(),
    "perframe": {"core"},
    "sim": {"core"},
    "baseline": {"core", "perframe"},
    "engine": {"core", "perframe", "factors"},
    "points": {"core", "perframe", "factors", "engine"},
    "calib": {"core", "perframe", "factors", "engine"},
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

    # import_ndi: the NDI importer's parser/runner, wired into the `import` subcommand (not one of its own)
    helpers = {"__init__", "main", "common", "progress", "import_ndi"}
    modules = {p.stem for p in (ROOT / "graphmocap" / "cli").glob("*.py")} - helpers
    assert {m.__name__.rsplit(".", 1)[1] for m in SUBCOMMANDS} == modules
    assert all(callable(getattr(m, "register", None)) for m in SUBCOMMANDS)
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    # each module registers the subcommand of its own name (``<keyword>_cmd.py`` for a Python keyword: import)
    assert set(sub.choices) == {
        m.removesuffix("_cmd") if keyword.iskeyword(m.removesuffix("_cmd")) else m for m in modules
    }


# ---------------------------------------------------------------- module-level import graph: no cycles


def module_name(path: Path) -> str:
    """Dotted module of a source file (``factors/x.py`` installs as ``graphmocap.factors.x``; a package's
    ``__init__.py`` is the package)."""
    rel = path.relative_to(ROOT).with_suffix("").parts
    parts = ("graphmocap", *rel) if rel[0] == "factors" else rel
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def module_imports(name: str, source: str, modules: set[str], is_package: bool = False) -> set[str]:
    """The graphmocap modules that module ``name`` imports (every import statement, also inside functions and
    ``TYPE_CHECKING`` blocks; relative imports resolved). ``from a.b import c`` names module ``a.b.c`` when that
    is a module, else ``a.b``; ``import a.b.c`` names the longest prefix that is a module. The parent packages
    that Python runs on the way are not edges (a package re-exporting its submodules is no cycle)."""
    out = set()
    base = name.split(".") if is_package else name.split(".")[:-1]
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            mod = node.module or ""
            if node.level:
                up = base[: len(base) - (node.level - 1)]
                mod = ".".join([*up, mod] if mod else up)
            targets = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in modules else mod for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in modules:
                t = t.rpartition(".")[0]
            if t and t != name:
                out.add(t)
    return out


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (each an import cycle), sorted (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            scc = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                scc.append(w)
                if w == v:
                    break
            if len(scc) > 1:
                cycles.append(sorted(scc))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(cycles)


def source_graph() -> dict[str, set[str]]:
    """The module-level import graph of graphmocap/ (and factors/) from the source."""
    files = [*ROOT.glob("graphmocap/**/*.py"), *ROOT.glob("factors/*.py")]
    modules = {module_name(p): p for p in files}
    names = set(modules)
    return {
        m: module_imports(m, p.read_text(encoding="utf-8"), names, p.name == "__init__.py") for m, p in modules.items()
    }


def test_no_import_cycles_between_modules() -> None:
    graph = source_graph()
    assert "graphmocap.engine.batch.problem" in graph["graphmocap.engine.batch.snooping"]  # (the graph sees edges)
    cycles = import_cycles(graph)
    assert not cycles, "import cycles (lazy imports count):\n" + "\n".join(" <-> ".join(c) for c in cycles)


def test_the_cycle_checker_catches_cycles() -> None:
    mods = {"graphmocap.a", "graphmocap.a.x", "graphmocap.a.y", "graphmocap.b"}
    lazy = "def f():\n    from graphmocap.a.x import g\n"
    assert module_imports("graphmocap.a.y", lazy, mods) == {"graphmocap.a.x"}
    assert module_imports("graphmocap.a.y", "from . import x\nfrom .x import g\n", mods) == {"graphmocap.a.x"}
    assert module_imports("graphmocap.a", "from .y import h\n", mods, is_package=True) == {"graphmocap.a.y"}
    assert module_imports("graphmocap.b", "import graphmocap.a.x.g\nimport numpy\n", mods) == {"graphmocap.a.x"}
    cyclic = {"graphmocap.a.x": {"graphmocap.a.y"}, "graphmocap.a.y": {"graphmocap.a.x"}, "graphmocap.b": set()}
    assert import_cycles(cyclic) == [["graphmocap.a.x", "graphmocap.a.y"]]
    three = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert import_cycles(three) == [["a", "b", "c"]]
    # a package importing its submodules, which import each other one way, is no cycle
    assert import_cycles({"p": {"p.x", "p.y"}, "p.x": set(), "p.y": {"p.x"}}) == []


def test_engine_parts_import_one_way() -> None:
    """The shared ``engine`` modules import neither ``engine.fixed_lag`` nor ``engine.batch``; the two smoothers'
    packages import not each other (docs/architecture.md)."""
    graph = source_graph()
    sub = ("graphmocap.engine.fixed_lag", "graphmocap.engine.batch")

    def part(m: str) -> str | None:
        if m.startswith(sub[0]):
            return sub[0]
        if m.startswith(sub[1]):
            return sub[1]
        return "shared" if m.startswith("graphmocap.engine.") else None

    bad = [
        f"{m} imports {t}"
        for m, targets in graph.items()
        if part(m) is not None
        for t in targets
        if part(t) in sub and part(t) != part(m)
    ]
    assert not bad, "\n".join(bad)


def test_engine_packages_re_export_their_public_names() -> None:
    import graphmocap.engine.batch as batch
    import graphmocap.engine.fixed_lag as fixed_lag
    from graphmocap.engine.batch.problem import solve_body
    from graphmocap.engine.batch.solve import track_batch
    from graphmocap.engine.fixed_lag.recorder import track_fixed_lag
    from graphmocap.engine.fixed_lag.tracker import FixedLagTracker

    for pkg in (batch, fixed_lag):
        missing = [n for n in pkg.__all__ if not hasattr(pkg, n)]
        assert not missing, f"{pkg.__name__} lacks {missing}"
    assert (fixed_lag.FixedLagTracker, fixed_lag.track_fixed_lag) == (FixedLagTracker, track_fixed_lag)
    assert (batch.track_batch, batch.solve_body) == (track_batch, solve_body)
