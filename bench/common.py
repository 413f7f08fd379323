"""What every benchmark states about the machine it ran on."""

from __future__ import annotations

import os
import platform
import sqlite3
from pathlib import Path


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def load() -> str:
    """The 1, 5 and 15 minute load averages (the machine may be shared)."""
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def machine() -> str:
    """Cores, CPU model, Python, torch if installed, SQLite, and the OS."""
    parts = [f"{os.cpu_count()} cores ({cpu_model()})", f"Python {platform.python_version()}"]
    try:
        import torch

        parts.append(f"torch {torch.__version__}")
    except ImportError:
        pass
    parts += [f"SQLite {sqlite3.sqlite_version}", f"{platform.system()} {platform.release()}"]
    return ", ".join(parts)
