"""Resumable checkpoints: one file holding everything needed to continue exactly."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch


def save_checkpoint(state: dict[str, Any], path: Path) -> Path:
    """Write atomically (temp file + rename) so a crash never leaves a torn checkpoint."""
    tmp = path.with_name(path.name + ".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)
    return path


def load_checkpoint(path: Path) -> dict[str, Any]:
    # weights_only=False: the state holds numpy RNG states and arrays written by
    # this program; checkpoints from untrusted sources must not be loaded.
    return torch.load(path, map_location="cpu", weights_only=False)
