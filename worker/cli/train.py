"""``ugarl train``: train one run in the terminal and write a run folder.

Every ``TrainConfig`` field is a flag (``--dropout 0.2``, ``--ucb-rho 0.5``,
``--obstacle-pos 1.3 0.9 0.5``); the config model validates them before any
training starts, so a bad value is reported with its field's name.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import types
import typing
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from worker.contract.config import TrainConfig
from worker.contract.naming import folder_name, run_name

# Short aliases used in the paper's vocabulary and the README.
ALIASES = {"dropout": ["--p"]}


def _field_type(annotation: Any) -> tuple[Any, int | None]:
    """argparse ``type`` and ``nargs`` for a config field's annotation."""
    origin = typing.get_origin(annotation)
    if origin is typing.Literal:
        return str, None
    if origin in (typing.Union, types.UnionType):
        inner = [a for a in typing.get_args(annotation) if a is not type(None)]
        return _field_type(inner[0])
    if origin is tuple:
        args = typing.get_args(annotation)
        return args[0], len(args)
    if annotation is bool:
        return _parse_bool, None
    return annotation, None


def _parse_bool(text: str) -> bool:
    if text.lower() in ("1", "true", "yes", "on"):
        return True
    if text.lower() in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    """One flag per ``TrainConfig`` field; unset flags keep the model's defaults."""
    group = parser.add_argument_group("training config (worker.contract.config.TrainConfig)")
    for name, info in TrainConfig.model_fields.items():
        kind, nargs = _field_type(info.annotation)
        flag = "--" + name.replace("_", "-")
        extra: dict[str, Any] = {}
        if typing.get_origin(info.annotation) is typing.Literal:
            extra["choices"] = typing.get_args(info.annotation)
        group.add_argument(
            flag,
            *ALIASES.get(name, []),
            dest=name,
            type=kind,
            nargs=nargs,
            default=None,
            help=f"{info.description} (default: {info.default})",
            **extra,
        )


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    values = {
        name: getattr(args, name)
        for name in TrainConfig.model_fields
        if getattr(args, name, None) is not None
    }
    if getattr(args, "config", None):
        base = json.loads(Path(args.config).read_text())
        values = {**base, **values}
    return TrainConfig(**values)


def format_validation_error(err: ValidationError) -> str:
    lines = []
    for e in err.errors():
        field = ".".join(str(p) for p in e["loc"]) or e["msg"].split(":")[0].removeprefix(
            "Value error, "
        )
        lines.append(f"  {field}: {e['msg'].removeprefix('Value error, ')}")
    return "invalid training config:\n" + "\n".join(lines)


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "train",
        help="train one run in the terminal",
        description="Train DDPG+HER with a (Bayesian) critic and write a run folder.",
    )
    p.add_argument("--out", type=Path, default=None, help="run folder (default runs/<name>-<time>)")
    p.add_argument("--resume", type=Path, default=None, help="checkpoint.pt to continue from")
    p.add_argument("--config", type=Path, default=None, help="JSON file with config values")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_config_arguments(p)
    p.set_defaults(func=run_train)
    return p


def run_train(args: argparse.Namespace) -> int:
    from worker.core.reporting import Reporter, RunFolderReporter
    from worker.core.train import CheckpointMismatch, TrainingDiverged, train

    try:
        if args.resume is not None and args.config is None and args.out is None:
            args.out = args.resume.parent
        if args.resume is not None and args.config is None:
            saved = args.resume.parent / "config.json"
            if saved.exists():
                args.config = saved
        cfg = config_from_args(args)
    except ValidationError as err:
        print(format_validation_error(err), file=sys.stderr)
        return 2
    name = run_name(cfg.model_dump(mode="json"))
    out = args.out or Path("runs") / f"{folder_name(name)}-{time.strftime('%Y%m%d-%H%M%S')}"
    resume_episode = resume_epoch = None
    done_steps = 0
    if args.resume is not None:
        if not args.resume.exists():
            print(f"--resume: no checkpoint at {args.resume}", file=sys.stderr)
            return 2
        from worker.core.checkpoint import CheckpointRefused, load_checkpoint

        try:
            state = load_checkpoint(args.resume)
        except CheckpointRefused as err:
            print(f"--resume: {err}", file=sys.stderr)
            return 2
        resume_episode, resume_epoch = int(state["episodes"]), int(state["epoch"])
        done_steps = int(state["env_steps"])
    folder = RunFolderReporter(out, resume_episode=resume_episode, resume_epoch=resume_epoch)
    reporter: Reporter = folder
    progress = None
    if not args.no_progress:
        from worker.cli.progress import ProgressReporter

        reporter = progress = ProgressReporter(reporter, cfg.steps, done_steps)
    try:
        result = train(cfg, out, reporter, resume=args.resume, recording_id=name)
    except TrainingDiverged as err:
        print(f"training diverged: {err}", file=sys.stderr)
        return 1
    except CheckpointMismatch as err:
        print(f"--resume: {err}", file=sys.stderr)
        return 2
    finally:
        if progress is not None:
            progress.close()
        folder.close()
    print(
        f"{out}: {result.episodes} episodes, {result.env_steps} env steps "
        f"in {result.wall_time:.1f} s; "
        f"final test success {result.final_test_success}"
    )
    if (out / "recording.rrd").exists():
        print(f"recording ({cfg.record}): rerun {out / 'recording.rrd'}")
    return 0
