"""One source for the version: ``graphmocap.__version__``, read by setuptools and printed by ``--version``."""

from __future__ import annotations

import importlib.metadata

import pytest

import graphmocap
from graphmocap.cli.main import main


def test_version_flag_prints_the_package_version(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out.strip() == f"graphmocap {graphmocap.__version__}"


def test_installed_metadata_carries_the_package_version():
    # pyproject's [tool.setuptools.dynamic] version = graphmocap.__version__ (a stale install: pip install -e . again)
    assert importlib.metadata.version("graphmocap") == graphmocap.__version__
