"""The ``ugarl`` entry point: every command registered, none pointing at a missing script."""

from __future__ import annotations

import argparse

import pytest

from ugarl import serve
from ugarl.main import build_parser, main
from worker.cli import bench


def test_every_command_is_registered(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as done:
        main(["--help"])
    assert done.value.code == 0
    out = capsys.readouterr().out
    for command in ("train", "worker", "sweep", "bench", "serve", "study", "db"):
        assert command in out


def test_no_command_prints_help_and_fails(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([]) == 2
    assert "usage: ugarl" in capsys.readouterr().out


def test_every_benchmark_has_its_script() -> None:
    missing = [n for n in bench.BENCHMARKS if not (bench.ROOT / "bench" / f"bench_{n}.py").exists()]
    assert not missing


def test_serve_flags_become_settings(tmp_path) -> None:
    args = build_parser().parse_args(
        ["serve", "--port", "8123", "--workers", "0", "--data-dir", str(tmp_path)]
    )
    assert args.func is serve.run_serve
    settings = serve.settings_from_args(args)
    assert settings.port == 8123 and settings.workers == 0
    bad = argparse.Namespace(**{**vars(args), "port": -5})
    with pytest.raises(ValueError):
        serve.settings_from_args(bad)
