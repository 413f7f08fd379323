"""The one run-name rule, and the folder name derived from it.

A run is named ``task/critic/key=value.../s<seed>``: the task and critic, then
the sweep values that distinguish it from its siblings (in grid order), then
the seed; a sweep with a name puts that name in place of task and critic.
The API names every run so; ``ugarl train`` names its run folder with
:func:`folder_name` of the same name.
"""

from __future__ import annotations

import re
from typing import Any

_UNSAFE = re.compile(r"[^A-Za-z0-9._=+-]")


def run_name(
    config: dict[str, Any], point: dict[str, Any] | None = None, name: str | None = None
) -> str:
    """``task/critic/key=value.../s<seed>`` (or ``name/key=value.../s<seed>``).

    ``config`` is the run's full config (a ``TrainConfig`` dump), ``point`` the
    sweep values that made it, ``name`` the sweep's name.
    """
    parts = [name] if name else [str(config["task"]), str(config["critic"])]
    for key, value in (point or {}).items():
        if key == "seed" or (not name and key in ("task", "critic")):
            continue
        parts.append(f"{key}={value}")
    parts.append(f"s{config['seed']}")
    return "/".join(parts)


def folder_name(name: str) -> str:
    """A run name as one path component: ``/`` becomes ``-``, other unsafe characters ``_``.

    ``reach_2d/mc_dropout/dropout=0.1/s0`` -> ``reach_2d-mc_dropout-dropout=0.1-s0``.
    Safe on Linux, macOS and Windows file systems and in shells.
    """
    return _UNSAFE.sub("_", name.replace("/", "-")).strip(".") or "run"


def continued_name(name: str, seed: int, steps: int) -> str:
    """The name of a run that continues ``name`` to ``steps``: its ``steps=`` part says so.

    ``push/nn/s0`` -> ``push/nn/steps=1000000/s0``; an existing ``steps=`` part is replaced.
    """
    parts = [p for p in name.split("/") if not p.startswith("steps=")]
    at = len(parts) - 1 if parts and parts[-1] == f"s{seed}" else len(parts)
    return "/".join([*parts[:at], f"steps={steps}", *parts[at:]])


def recording_id(run_id: int) -> str:
    """The Rerun recording id of a run's recording (one recording per run, however resumed)."""
    return f"run-{int(run_id)}"
