"""``ugarl bnn moons`` end to end on a small problem: files, JSON lines, bad options."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from ugarl.main import main

ROOT = Path(__file__).resolve().parents[3]


@pytest.mark.slow
def test_moons_writes_png_and_csvs(tmp_path: Path) -> None:
    rc = main(
        ["bnn", "moons", "--models", "gp,kbnn", "--n-samples", "120", "--grid", "12",
         "--out", str(tmp_path)]
    )  # fmt: skip
    assert rc == 0
    rows = list(csv.DictReader((tmp_path / "fig2.csv").open()))
    assert [r["model"] for r in rows] == ["gp", "kbnn"] and rows[0]["panel"] == "a"
    assert all(0.5 < float(r["accuracy"]) <= 1.0 for r in rows)
    grid = list(csv.DictReader((tmp_path / "fig2-grid.csv").open()))
    assert len(grid) == 2 * 12 * 12
    assert (tmp_path / "fig2.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_moons_json_lines_report_progress_then_the_result() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "ugarl.main", "bnn", "moons", "--json", "--models", "gp",
         "--n-samples", "60", "--grid", "10"],
        cwd=ROOT, capture_output=True, text=True, timeout=120, check=True,
    )  # fmt: skip
    events = [json.loads(line) for line in out.stdout.splitlines()]
    assert events[0]["event"] == "progress" and events[0]["fraction"] == 0.0
    assert any(e["event"] == "progress" and e["done"] for e in events)
    result = events[-1]["result"]
    assert events[-1]["event"] == "result" and result["config"]["n_samples"] == 60
    assert len(result["panels"][0]["mean"]) == 10


def test_moons_rejects_a_sample_count_above_the_cap(capsys) -> None:
    assert main(["bnn", "moons", "--n-samples", "100000"]) == 2
    assert "--n-samples" in capsys.readouterr().err
