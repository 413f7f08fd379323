"""Resumable checkpoints: one file holding everything needed to continue exactly.

The file is a ``torch.save`` zip whose pickle holds nothing but tensors and plain
containers (dict, list, tuple, str, int, float, bool, None), so it loads with
``torch.load(weights_only=True)``: unpickling cannot construct any other object or call
any function, which is what makes a checkpoint from an untrusted uploader safe to read.
numpy arrays (replay contents, normaliser sums, policy snapshots of pending evaluations)
are stored as tensors sharing their memory, tagged ``{NDARRAY: tensor}`` so they come back
as arrays; random generator states are plain dicts of ints or byte tensors already. Any
file that is not in this format is refused with :class:`CheckpointRefused`, never unpickled
any further.
"""

from __future__ import annotations

import os
import pickle
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

#: Identifies the format; a file without it is not a ugarl checkpoint.
FORMAT = "ugarl-checkpoint/2"
#: The tag of a numpy array stored as a tensor.
NDARRAY = "__ndarray__"


class CheckpointRefused(ValueError):
    """A checkpoint file that is not in the safe format (or not readable at all)."""


def encode(value: Any) -> Any:
    """``value`` with every numpy array as a tagged tensor and numpy scalars as Python ones."""
    if isinstance(value, np.ndarray):
        return {NDARRAY: torch.from_numpy(np.ascontiguousarray(value))}
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        return type(value)((k, encode(v)) for k, v in value.items())
    if isinstance(value, list | tuple):
        return type(value)(encode(v) for v in value)
    return value


def decode(value: Any) -> Any:
    """The inverse of :func:`encode` (tagged tensors back to numpy arrays)."""
    if isinstance(value, dict):
        if len(value) == 1 and NDARRAY in value:
            return value[NDARRAY].numpy()
        return type(value)((k, decode(v)) for k, v in value.items())
    if isinstance(value, list | tuple):
        return type(value)(decode(v) for v in value)
    return value


def save_checkpoint(state: dict[str, Any], path: Path) -> Path:
    """Write atomically (temp file + rename) so a crash never leaves a torn checkpoint."""
    tmp = path.with_name(path.name + ".tmp")
    torch.save({"format": FORMAT, "state": encode(state)}, tmp)
    os.replace(tmp, path)
    return path


def load_checkpoint(path: Path) -> dict[str, Any]:
    """The state saved by :func:`save_checkpoint`; :class:`CheckpointRefused` for anything else."""
    try:
        raw = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        # The restricted unpickler stopped at an object that is not plain data.
        why = str(exc).split("WeightsUnpickler error:", 1)[-1].strip().splitlines()[0]
        raise CheckpointRefused(
            f"checkpoint {path} refused: it holds objects other than tensors and plain data "
            f"({why[:200]}); it was not loaded"
        ) from None
    except (RuntimeError, EOFError, OSError, ValueError, zipfile.BadZipFile) as exc:
        raise CheckpointRefused(
            f"checkpoint {path} refused: unreadable ({type(exc).__name__}: "
            f"{str(exc).strip()[:200]})"
        ) from None
    if not isinstance(raw, dict) or raw.get("format") != FORMAT:
        raise CheckpointRefused(
            f"checkpoint {path} refused: not a ugarl checkpoint (format {FORMAT!r} expected)"
        )
    return decode(raw["state"])
