"""The code version: the image's baked-in value first, else git's description of the tree."""

from __future__ import annotations

import importlib.metadata
import subprocess
from pathlib import Path

import pytest

from worker.contract import version


def test_the_baked_in_version_wins_over_git(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(version.ENV_VAR, " v1.2-3-gabcdef012345 \n")
    assert version.code_version() == "v1.2-3-gabcdef012345"
    monkeypatch.setenv(version.ENV_VAR, "x" * 300)
    assert version.code_version() == "x" * 100  # the column's length


def test_without_it_git_describes_the_source_tree(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(version.ENV_VAR, "")
    expected = subprocess.run(
        ["git", "-C", str(version.SOURCE_ROOT), "describe", "--always", "--dirty", "--abbrev=12"],
        capture_output=True, text=True, check=True,
    ).stdout.strip()  # fmt: skip
    got = version.code_version()
    # The tree may turn dirty or clean between the two calls (other work in the checkout).
    assert got.removesuffix("-dirty") == expected.removesuffix("-dirty")


def test_without_git_the_package_version(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.delenv(version.ENV_VAR, raising=False)
    monkeypatch.setattr(version, "SOURCE_ROOT", tmp_path)  # no repository here
    assert version.code_version() == importlib.metadata.version("ugarl")
