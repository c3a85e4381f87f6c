"""Every command and code block the documentation shows is run or checked here.

Convention (README.md and docs/*.md): each ```bash / ```console / ```python block is preceded by an HTML
comment, invisible on the rendered page:

* ``<!-- test: run -->`` — the block runs here, in a fresh temporary folder holding a copy of
  ``examples/`` (as if at the repository root), with this interpreter's ``graphmocap`` and ``python``
  first on ``PATH``; a bash block runs under ``bash -euo pipefail``;
* ``<!-- test: check — why it cannot run here -->`` — the block is only checked (below).

A Python block on the site is a ``--8<--`` include of a file in ``examples/``, and every ``examples/*.py``
runs here. In every code block (and every inline code span) each ``graphmocap SUBCOMMAND`` must exist in
the CLI parser and every ``--option`` shown after it must appear in that subcommand's ``--help``.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs"
EXAMPLES = REPO / "examples"
DOC_FILES = [REPO / "README.md", *sorted(DOCS.glob("*.md"))]
#: included with --8<-- but written on other branches: may be absent until those are merged
OPTIONAL_SNIPPETS = {"CONTRIBUTING.md", "CHANGELOG.md"}
SHELL_LANGS = {"bash", "console", "sh", "shell"}
BLOCK_TIMEOUT_S = 180.0

_FENCE = re.compile(r"^```([A-Za-z0-9_+-]*)(?:\s.*)?$")  # ```lang [title="..."]
_MARKER = re.compile(r"<!--\s*test:\s*(run|check)\b(.*?)-->\s*$", re.S)
_SNIPPET = re.compile(r'^\s*--8<--\s+"([^"]+)"\s*$', re.M)


@dataclass(frozen=True)
class Block:
    path: Path
    line: int  # 1-based line of the opening fence
    lang: str
    body: str
    marker: str | None  # "run", "check" or None

    @property
    def where(self) -> str:
        return f"{self.path.relative_to(REPO)}:{self.line}"


def _blocks(path: Path) -> list[Block]:
    """The fenced code blocks of a Markdown file (fences at column 0), with their test marker."""
    lines = path.read_text(encoding="utf-8").splitlines()
    out: list[Block] = []
    i = 0
    while i < len(lines):
        m = _FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        start, lang = i, m.group(1).lower()
        j = i + 1
        while j < len(lines) and lines[j].rstrip() != "```":
            j += 1
        if j == len(lines):
            raise AssertionError(f"{path.relative_to(REPO)}:{start + 1}: code block not closed")
        before = "\n".join(lines[:start]).rstrip()
        marker = None
        if before.endswith("-->"):
            mm = _MARKER.search(before[before.rfind("<!--") :])
            marker = mm.group(1) if mm else None
        out.append(Block(path, start + 1, lang, "\n".join(lines[start + 1 : j]), marker))
        i = j + 1
    return out


ALL_BLOCKS = [b for p in DOC_FILES for b in _blocks(p)]
RUN_BLOCKS = [b for b in ALL_BLOCKS if b.marker == "run"]


def _env(tmp: Path) -> dict[str, str]:
    env = dict(os.environ)
    bindir = str(Path(sys.executable).parent)  # this venv's graphmocap and python
    env["PATH"] = bindir + os.pathsep + env.get("PATH", "")
    env["MPLBACKEND"] = "Agg"
    # LSL discovery stays on this machine in every block (the live block also sets it, as a user would)
    env.setdefault("LSLAPICFG", str(REPO / "configs" / "lsl" / "lsl_api.cfg"))
    env["HOME"] = env.get("HOME", str(tmp))
    return env


def _workdir(tmp_path: Path) -> Path:
    shutil.copytree(EXAMPLES, tmp_path / "examples")
    return tmp_path


def _run(cmd: list[str], cwd: Path, where: str) -> None:
    proc = subprocess.run(
        cmd, cwd=cwd, env=_env(cwd), capture_output=True, text=True, timeout=BLOCK_TIMEOUT_S, stdin=subprocess.DEVNULL
    )
    assert proc.returncode == 0, (
        f"{where}: exit status {proc.returncode}\n--- stdout\n{proc.stdout[-4000:]}\n--- stderr\n{proc.stderr[-4000:]}"
    )


# ---------------------------------------------------------------------------------------------- (a) examples
EXAMPLE_FILES = sorted(EXAMPLES.glob("*.py"))


def test_examples_exist():
    assert EXAMPLE_FILES, "examples/ has no *.py"


@pytest.mark.parametrize("example", EXAMPLE_FILES, ids=[p.name for p in EXAMPLE_FILES])
def test_example_runs(example: Path, tmp_path: Path):
    cwd = _workdir(tmp_path)
    _run([sys.executable, str(cwd / "examples" / example.name)], cwd, f"examples/{example.name}")


# ----------------------------------------------------------------------------------------- (b) runnable blocks
def _is_example_include(b: Block) -> bool:
    """A block that is nothing but ``--8<-- "examples/..."`` lines (run by test_example_runs)."""
    inc = _SNIPPET.findall(b.body)
    rest = _SNIPPET.sub("", b.body).strip()
    return bool(inc) and not rest and all(t.startswith("examples/") for t in inc)


def test_every_shell_and_python_block_is_marked():
    unmarked = [
        b.where
        for b in ALL_BLOCKS
        if b.lang in SHELL_LANGS | {"python"} and b.marker is None and not _is_example_include(b)
    ]
    assert not unmarked, f"blocks without <!-- test: run --> or <!-- test: check ... -->: {unmarked}"


def test_python_blocks_run():
    """A Python block either includes an examples/ file or is itself marked run: none is only shown."""
    shown = [b.where for b in ALL_BLOCKS if b.lang == "python" and b.marker != "run" and not _is_example_include(b)]
    assert not shown, f"Python blocks that no test runs: {shown}"


def test_snippet_includes_exist():
    for p in DOC_FILES:
        for target in _SNIPPET.findall(p.read_text(encoding="utf-8")):
            if target in OPTIONAL_SNIPPETS:  # a stand-in in docs/snippets/ until the real file is merged
                assert (REPO / target).is_file() or (DOCS / "snippets" / target).is_file(), target
                continue
            assert (REPO / target).is_file(), f"{p.relative_to(REPO)}: --8<-- {target!r} does not exist"


def _script(b: Block) -> str:
    if b.lang == "console":  # the commands are the lines after "$ "
        return "\n".join(line[2:] for line in b.body.splitlines() if line.startswith("$ "))
    return b.body


@pytest.mark.parametrize("block", RUN_BLOCKS, ids=[b.where for b in RUN_BLOCKS])
def test_block_runs(block: Block, tmp_path: Path):
    cwd = _workdir(tmp_path)
    if block.lang == "python":
        (cwd / "block.py").write_text(block.body + "\n", encoding="utf-8")
        _run([sys.executable, "block.py"], cwd, block.where)
    elif block.lang in SHELL_LANGS:
        _run(["bash", "-euo", "pipefail", "-c", _script(block)], cwd, block.where)
    else:
        pytest.fail(f"{block.where}: a {block.lang!r} block cannot be marked run")


# ------------------------------------------------------------------------------ (c) subcommands and options
_CMD = re.compile(r"(?:^|(?<=[\s$(`]))graphmocap\s+([a-z][a-z0-9-]*)(.*)$")  # SUBCOMMAND: a placeholder
_OPT = re.compile(r"(?<![\w-])--[A-Za-z][\w-]*")
_NOT_COMMAND_LANGS = {"python", "yaml", "ini", "json"}


def _commands(text: str, shell: bool) -> list[tuple[str, str]]:
    """``(subcommand, rest of the command)`` for every ``graphmocap SUB ...`` in ``text``.

    Commands are split at ``&&``, ``;``, `` | `` and `` & ``; in shell text a ``#`` starts a comment. An
    indented line after a command's line continues it (the synopsis layout), as does a trailing ``\\``."""
    lines = text.splitlines()
    if shell:
        lines = [re.sub(r"(^|\s)#.*$", "", line) for line in lines]
    logical: list[str] = []
    for line in lines:
        continues = logical and "graphmocap " in logical[-1] and "graphmocap " not in line
        if continues and line.strip() and (line[:1].isspace() or logical[-1].rstrip().endswith("\\")):
            logical[-1] += " " + line
        else:
            logical.append(line)
    out: list[tuple[str, str]] = []
    for line in logical:
        for segment in re.split(r"&&|;|\s\|\s|\s&(?=\s|$)", line):
            m = _CMD.search(segment)
            if m:
                out.append((m.group(1), m.group(2)))
    return out


def _mentions() -> list[tuple[str, str, str]]:
    """``(where, subcommand, rest)`` of every command in a code block or an inline code span."""
    found: list[tuple[str, str, str]] = []
    for p in DOC_FILES:
        text = p.read_text(encoding="utf-8")
        for b in _blocks(p):
            if b.lang in _NOT_COMMAND_LANGS:
                continue
            found += [(b.where, s, r) for s, r in _commands(b.body, b.lang in SHELL_LANGS)]
        prose = re.sub(r"^```.*?^```", "", text, flags=re.S | re.M)
        for span in re.findall(r"`([^`\n]+)`", prose):
            found += [(f"{p.relative_to(REPO)}: `{span}`", s, r) for s, r in _commands(span, False)]
    return found


@pytest.fixture(scope="module")
def cli_help() -> dict[str, str]:
    """Subcommand → its ``--help`` text (from the parser the CLI builds, no subprocess)."""
    import argparse

    from graphmocap.cli.main import build_parser

    parser = build_parser()
    subs = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    out = {name: sp.format_help() for name, sp in subs.choices.items()}
    for name, sp in subs.choices.items():  # nested formats (`graphmocap import survive ...`): "import survive"
        for nested in (a for a in sp._actions if isinstance(a, argparse._SubParsersAction)):
            out.update({f"{name} {fmt}": fp.format_help() for fmt, fp in nested.choices.items()})
    return out


def test_docs_name_commands():
    assert len(_mentions()) > 50  # the parser below finds the commands (not a vacuous check)


def test_every_documented_command_and_option_exists(cli_help: dict[str, str]):
    problems = []
    for where, sub, rest in _mentions():
        if sub not in cli_help:
            problems.append(f"{where}: no subcommand {sub!r}")
            continue
        words = rest.split()
        if words and f"{sub} {words[0]}" in cli_help:  # a nested format: its own options
            sub = f"{sub} {words[0]}"
        known = set(_OPT.findall(cli_help[sub]))
        problems += [f"{where}: graphmocap {sub} has no option {o}" for o in _OPT.findall(rest) if o not in known]
    assert not problems, "\n".join(problems)


def test_every_subcommand_is_documented(cli_help: dict[str, str]):
    named = {sub for _, sub, _ in _mentions()}
    cli_help = {k: v for k, v in cli_help.items() if " " not in k}  # top-level subcommands
    assert set(cli_help) <= named, f"subcommands the docs never show: {sorted(set(cli_help) - named)}"


def test_command_parser_catches_a_wrong_option(cli_help: dict[str, str]):
    """The check above can fail: an unknown subcommand and an unknown option are found."""
    cmds = _commands("graphmocap track take --method batch --no-such-option 1 && graphmocap nosuch x", True)
    assert cmds[0][0] == "track" and "--no-such-option" in _OPT.findall(cmds[0][1])
    assert "--no-such-option" not in set(_OPT.findall(cli_help["track"]))
    assert cmds[1][0] == "nosuch" and "nosuch" not in cli_help


# ------------------------------------------------------------------------------------------ the README itself
CI_COMMAND = "pip install '.[test]' && ruff check . && ruff format --check . && python -m pytest -q"


def test_readme_is_short_and_shows_the_ci_command():
    text = (REPO / "README.md").read_text(encoding="utf-8")
    assert len(text.splitlines()) <= 200
    assert "pip install . && graphmocap demo" in text
    shown = [b.body.strip() for b in _blocks(REPO / "README.md") if b.lang == "bash"]
    assert CI_COMMAND in shown, "the README's test command must be the one .ci/run runs"
    ci = (REPO / ".ci" / "run").read_text(encoding="utf-8").replace("pip install -q ", "pip install ")
    assert CI_COMMAND in ci, ".ci/run no longer runs the README's test command (pip's -q aside)"
