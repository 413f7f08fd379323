"""``bench/study_cost.py``: resuming into a file of the older layout loses nothing, and a
whole (tiny) rep writes the machine probe beside each run's wall time."""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[2] / "bench"
sys.path.insert(0, str(BENCH))

import study_cost  # noqa: E402  (bench/study_cost.py)

OLD = study_cost.COLUMNS[:-2]  # the layout of the registered 5 reps (no probe columns)


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def test_resume_upgrades_an_old_file_and_skips_its_rows(tmp_path: Path) -> None:
    out = tmp_path / "cost.csv"
    old = ["0", "nn", "reach", "200", "0", "12.500", "2026-12-20T20:52:32+00:00", "0.50", "0.2"]
    out.write_text(",".join(OLD) + "\n" + ",".join(old) + "\n", encoding="utf-8")

    study_cost.main(
        ["--task", "reach", "--steps", "200", "--reps", "1", "--critics", "nn,mc_dropout",
         "--out", str(out), "--resume"]
    )  # fmt: skip

    rows = _rows(out)
    assert tuple(rows[0]) == study_cost.COLUMNS
    assert [(r["rep"], r["critic"]) for r in rows] == [("0", "nn"), ("0", "mc_dropout")]
    assert [rows[0][c] for c in OLD] == old  # the old row, cell for cell
    assert rows[0]["probe_ms_before"] == rows[0]["probe_ms_after"] == ""
    new = rows[1]
    assert float(new["seconds"]) > 0
    assert 0 < float(new["probe_ms_before"]) < 1000
    assert 0 < float(new["probe_ms_after"]) < 1000


def test_resume_refuses_a_file_with_unknown_columns(tmp_path: Path) -> None:
    out = tmp_path / "cost.csv"
    out.write_text("rep,critic,speed\n0,nn,3\n", encoding="utf-8")
    with pytest.raises(SystemExit, match="unknown columns"):
        study_cost.main(["--steps", "200", "--reps", "1", "--out", str(out), "--resume"])
    assert out.read_text(encoding="utf-8") == "rep,critic,speed\n0,nn,3\n"
