"""``ugarl train`` as a user runs it: a real process writing a run folder."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

SMALL = [
    "--task", "reach_2d", "--hidden", "32", "--layers", "2", "--batch-size", "32",
    "--n-candidates", "32", "--grid-size", "4", "--eval-every", "2", "--eval-episodes", "1",
    "--updates-per-cycle", "5", "--checkpoint-every", "2",
]  # fmt: skip


def ugarl(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "ugarl.main", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
        env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(Path(__file__).resolve().parents[3])},
    )


def lines(path: Path) -> list[dict]:
    return [json.loads(x) for x in path.read_text().splitlines()]


@pytest.mark.slow
def test_train_writes_a_run_folder_and_resumes(tmp_path: Path) -> None:
    out = tmp_path / "run"
    done = ugarl(
        "train", *SMALL, "--critic", "mc_dropout", "--dropout", "0.2", "--steps", "300",
        "--out", str(out), "--record", "all", cwd=tmp_path,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "6 episodes, 300 env steps" in done.stdout
    assert json.loads((out / "config.json").read_text())["dropout"] == 0.2
    assert [e["episode"] for e in lines(out / "episodes.jsonl")] == list(range(6))
    assert len(lines(out / "evaluations.jsonl")) == 3
    assert len(lines(out / "grids.jsonl")) == 6
    assert (out / "recording.rrd").stat().st_size > 1000
    assert f"rerun {out / 'recording.rrd'}" in done.stdout
    # Extend the budget and resume from the final checkpoint: rows continue, none repeat.
    config = json.loads((out / "config.json").read_text())
    config["steps"] = 400
    (tmp_path / "longer.json").write_text(json.dumps(config))
    again = ugarl(
        "train", "--config", str(tmp_path / "longer.json"), "--resume", str(out / "checkpoint.pt"),
        "--out", str(out), "--no-progress", cwd=tmp_path,
    )  # fmt: skip
    assert again.returncode == 0, again.stderr
    assert [e["episode"] for e in lines(out / "episodes.jsonl")] == list(range(8))
    config["dropout"] = 0.3
    (tmp_path / "other.json").write_text(json.dumps(config))
    other = ugarl(
        "train", "--config", str(tmp_path / "other.json"), "--resume", str(out / "checkpoint.pt"),
        "--out", str(tmp_path / "other"), "--no-progress", cwd=tmp_path,
    )  # fmt: skip
    assert other.returncode == 2 and "changed: dropout" in other.stderr
    assert "Traceback" not in other.stderr


@pytest.mark.slow
def test_bad_flags_name_the_field_before_training(tmp_path: Path) -> None:
    done = ugarl(
        "train", "--critic", "ensemble", "--ucb-rho", "0.5", "--dropout", "1.5",
        "--n-candidates", "0", "--steps", "-1", "--grid-size", "100000", cwd=tmp_path,
    )  # fmt: skip
    assert done.returncode == 2
    for field in ("ucb_rho", "dropout", "n_candidates", "steps", "grid_size"):
        assert f"  {field}:" in done.stderr
    assert not (tmp_path / "runs").exists()
    unknown = ugarl("train", "--task", "walk", cwd=tmp_path)
    assert unknown.returncode == 2 and "--task" in unknown.stderr
