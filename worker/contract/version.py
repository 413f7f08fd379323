"""The code version recorded with every run: baked into the image, else git's, else the package."""

from __future__ import annotations

import importlib.metadata
import os
import subprocess
from pathlib import Path

SOURCE_ROOT = Path(__file__).resolve().parents[2]
#: Set by the image (the Dockerfile's build argument of the same name, from ``git describe``
#: at build time): an image carries no ``.git``, so it cannot ask git at run time.
ENV_VAR = "UGARL_CODE_VERSION"


def code_version() -> str:
    """``$UGARL_CODE_VERSION`` if set, else ``git describe`` of the source tree (``-dirty`` if
    modified), else the package version.

    Both the server and each worker record it: a remote worker's code can differ from the
    server's, and a run should say which code trained it.
    """
    baked = os.environ.get(ENV_VAR, "").strip()
    if baked:
        return baked[:100]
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
