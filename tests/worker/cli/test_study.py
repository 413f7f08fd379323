"""``ugarl study`` parses its arguments and refuses bad input before touching the API."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from ugarl.main import main

REPO = Path(__file__).resolve().parents[3]


def test_unknown_study_is_a_clear_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["study", "status", "no-such-study", "--api", "http://127.0.0.1:9"]) == 2
    assert "no study file" in capsys.readouterr().err


def test_bad_seeds_and_figures_are_refused(capsys: pytest.CaptureFixture[str]) -> None:
    # Nothing listens on port 9: the errors must come before any request.
    assert main(["study", "run", "smoke", "--api", "http://127.0.0.1:9", "--seeds", "x"]) == 2
    assert "seeds:" in capsys.readouterr().err
    assert main(["study", "run", "smoke", "--api", "http://127.0.0.1:9", "--only", "fig9"]) == 2
    assert "no figure fig9 in smoke" in capsys.readouterr().err
    assert main(["study", "run", "smoke", "--api", "http://127.0.0.1:9", "--where", "task"]) == 2
    assert "'task' is not key=value" in capsys.readouterr().err
    assert main(["study", "run", "paper", "--api", "http://127.0.0.1:9", "--where", "task=x"]) == 2
    assert "--where task=x: selects none" in capsys.readouterr().err


def test_a_bad_snapshot_is_a_clear_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = ["--out", str(tmp_path / "report")]
    assert main(["study", "report", "paper", "--from", str(tmp_path / "none"), *out]) == 2
    assert "runs.csv: No such file or directory" in capsys.readouterr().err
    bad = tmp_path / "bad"
    shutil.copytree(REPO / "docs" / "reproduction" / "registered" / "data", bad)
    runs = (bad / "runs.csv").read_text(encoding="utf-8").splitlines()
    (bad / "runs.csv").write_text("\n".join([runs[0], "7,succeeded,x"]) + "\n", encoding="utf-8")
    assert main(["study", "report", "paper", "--from", str(bad), *out]) == 2
    assert "runs.csv line 2: " in capsys.readouterr().err
    assert not (tmp_path / "report").exists()
