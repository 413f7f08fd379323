"""The code version recorded with every run: git sha of the source tree, else the package's."""

from __future__ import annotations

import importlib.metadata
import subprocess
from pathlib import Path

SOURCE_ROOT = Path(__file__).resolve().parents[2]


def code_version() -> str:
    """``git describe`` of the source tree (``-dirty`` if modified), else the package version.

    Both the server and each worker record it: a remote worker's code can differ from the
    server's, and a run should say which code trained it.
    """
    try:
        sha = subprocess.run(
            ["git", "-C", str(SOURCE_ROOT), "describe", "--always", "--dirty", "--abbrev=12"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
        if sha:
            return sha[:100]
    except (OSError, subprocess.SubprocessError):
        pass
    try:
        return importlib.metadata.version("ugarl")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"
