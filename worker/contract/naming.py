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
