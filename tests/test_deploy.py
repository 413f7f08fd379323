"""docker-compose.yml, Dockerfile and .env.example, checked without a Docker engine.

The compose file validates against the Compose Specification's JSON schema; every
``ugarl`` command in it (and the image's CMD) parses with the CLI's own parser;
every variable it hands the ugarl containers is a setting of the service; every
variable it reads is listed in .env.example; the Dockerfile's commands are the
README's "Deploy" commands.
"""

from __future__ import annotations

import fnmatch
import json
import posixpath
import re
import shlex
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import pytest
from ruamel.yaml import YAML

from backend.settings import ENV_VARS

REPO = Path(__file__).resolve().parents[1]
COMPOSE = REPO / "docker-compose.yml"
DOCKERFILE = REPO / "Dockerfile"
ENV_EXAMPLE = REPO / ".env.example"
#: Services that run the ugarl image (the postgres service takes the postgres image's variables).
UGARL_SERVICES = ("api", "worker", "ray-head")


def _compose() -> dict[str, Any]:
    return YAML(typ="safe").load(COMPOSE.read_text())


def _validate(path: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "check_jsonschema", "--builtin-schema", "vendor.compose-spec",
         str(path)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip


def _parse(argv: list[str]) -> Any:
    """``argv`` (without ``ugarl``) through the ``ugarl`` entry point's own argparse parser."""
    from ugarl.main import build_parser

    try:
        return build_parser().parse_args(argv)
    except SystemExit as exc:
        pytest.fail(f"`ugarl {shlex.join(argv)}` does not parse (exit {exc.code})")


def _dockerfile() -> list[tuple[str, str]]:
    """(instruction, argument) pairs with continuation lines joined."""
    text = re.sub(r"\\\n\s*", " ", DOCKERFILE.read_text())
    out = []
    for line in text.splitlines():
        if line.strip() and not line.lstrip().startswith("#"):
            instruction, _, rest = line.strip().partition(" ")
            out.append((instruction.upper(), rest.strip()))
    return out


def _exec_form(argument: str) -> list[str]:
    value = json.loads(argument)
    assert isinstance(value, list), f"use the exec form: {argument}"
    return value


@pytest.mark.slow
def test_compose_file_validates_against_the_compose_spec(tmp_path: Path) -> None:
    out = _validate(COMPOSE)
    assert out.returncode == 0, out.stdout + out.stderr
    # The check has teeth: a misspelled condition is caught.
    broken = tmp_path / "docker-compose.yml"
    broken.write_text(COMPOSE.read_text().replace("service_healthy", "service_healty", 1))
    assert _validate(broken).returncode != 0


def test_every_command_is_a_real_ugarl_command_with_real_flags() -> None:
    services = _compose()["services"]
    api = _parse(services["api"]["command"][1:])
    assert (api.command, api.workers, api.host) == ("serve", 0, "0.0.0.0")
    worker = _parse(services["worker"]["command"][1:])
    assert (worker.command, worker.api) == ("worker", "http://api:8000")
    ray = _parse(services["ray-head"]["command"][1:])
    assert (ray.command, ray.executor, ray.workers) == ("serve", "ray", 0)
    assert services["ray-head"]["profiles"] == ["ray-head"]
    for name in UGARL_SERVICES:
        assert services[name]["command"][0] == "ugarl", name
    # ... and the parser refuses what is not a flag.
    with pytest.raises(pytest.fail.Exception):
        _parse(["serve", "--wokers", "0"])


def test_ugarl_containers_get_only_real_settings_and_a_required_token() -> None:
    services = _compose()["services"]
    settings = set(ENV_VARS.values())
    for name in UGARL_SERVICES:
        env = services[name]["environment"]
        unknown = sorted(set(env) - settings)
        assert not unknown, f"{name} sets {unknown}, which are not settings (backend/settings.py)"
        # Workers hold only the worker credential; the server checks both kinds.
        required = (
            ("UGARL_WORKER_TOKEN",) if name == "worker" else ("UGARL_TOKEN", "UGARL_WORKER_TOKEN")
        )
        for var in required:
            assert env[var].startswith(f"${{{var}:?"), f"{name}: {var} not required"
        if name == "worker":
            assert "UGARL_TOKEN" not in env, "workers must not hold the users' token"
    for name in ("api", "ray-head"):
        assert services[name]["environment"]["DATABASE_URL"].startswith("postgresql+psycopg://")
        assert services[name]["depends_on"]["postgres"]["condition"] == "service_healthy"
        assert "checkpoints:/data/checkpoints" in services[name]["volumes"]
    assert services["worker"]["depends_on"]["api"]["condition"] == "service_healthy"
    assert "ports" not in services["worker"] and "container_name" not in services["worker"]
    postgres = services["postgres"]
    assert postgres["healthcheck"]["test"] and postgres["volumes"] == [
        "pgdata:/var/lib/postgresql/data"
    ]


def test_env_example_lists_every_variable_the_compose_file_reads() -> None:
    used = set(re.findall(r"\$\{(\w+)", COMPOSE.read_text()))
    listed = {
        line.split("=", 1)[0]
        for line in ENV_EXAMPLE.read_text().splitlines()
        if line.strip() and not line.startswith("#")
    }
    assert used == listed, (sorted(used - listed), sorted(listed - used))


def test_dockerfile_runs_the_readmes_commands_as_a_non_root_user() -> None:
    steps = _dockerfile()
    readme = (REPO / "README.md").read_text()
    deploy = readme[readme.index("## Deploy") :]
    runs = [arg for ins, arg in steps if ins == "RUN" and arg.startswith("pip install")]
    assert len(runs) == 2, runs
    for command in runs:
        assert f"\n{command}\n" in deploy, f"README's Deploy section lacks `{command}`"
    (cmd,) = [_exec_form(arg) for ins, arg in steps if ins == "CMD"]
    assert f"\n{shlex.join(cmd)}\n" in deploy
    assert cmd[0] == "ugarl" and _parse(cmd[1:]).command == "serve"

    # The CPU build of exactly the torch that pyproject pins; every other pin exact.
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    pins = project["dependencies"]
    assert f"pip install {next(p for p in pins if p.startswith('torch=='))} " in runs[0]
    assert "--index-url https://download.pytorch.org/whl/cpu" in runs[0]
    loose = [p for p in pins if "==" not in p]
    assert not loose, f"unpinned dependencies: {loose}"

    users = [arg for ins, arg in steps if ins == "USER"]
    assert users and users[-1] not in ("root", "0")
    order = [ins for ins, _ in steps]
    assert order.index("USER") < order.index("CMD")
    (check,) = [arg for ins, arg in steps if ins == "HEALTHCHECK"]
    assert "http://127.0.0.1:8000/api/health" in check


def test_the_healthcheck_path_is_the_apis_health_route(tmp_path: Path) -> None:
    from backend.app import create_app
    from backend.settings import Settings

    app = create_app(Settings(database_url=f"sqlite:///{tmp_path / 'e.db'}", data_dir=tmp_path))
    assert "get" in app.openapi()["paths"]["/api/health"]


# --------------------------------------------------------------------------- the image's files


def _dockerignore() -> list[tuple[bool, str]]:
    """(exception, pattern) per line of .dockerignore, in order (a later line wins)."""
    path = REPO / ".dockerignore"
    if not path.is_file():
        return []
    out = []
    for line in path.read_text().splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            out.append((line.startswith("!"), line.lstrip("!").strip("/")))
    return out


def _ignored(rel: str, rules: list[tuple[bool, str]]) -> bool:
    """Docker's rule: a path is excluded when the last pattern matching it or a parent folder
    is not an exception; ``**`` matches any number of folders."""
    parts = rel.split("/")
    prefixes = ["/".join(parts[: k + 1]) for k in range(len(parts))]
    ignored = False
    for exception, pattern in rules:
        regex = re.escape(pattern).replace(r"\*\*/", "(?:.*/)?").replace(r"\*\*", ".*")
        regex = regex.replace(r"\*", "[^/]*").replace(r"\?", "[^/]")
        if any(re.fullmatch(regex, p) for p in prefixes):
            ignored = not exception
    return ignored


def _tracked() -> list[str]:
    out = subprocess.run(
        ["git", "ls-files"], cwd=REPO, capture_output=True, text=True, check=True
    ).stdout.splitlines()
    return [p for p in out if (REPO / p).is_file()]


def image_files(
    steps: list[tuple[str, str]] | None = None, extra: tuple[str, ...] = ()
) -> set[str]:
    """The absolute paths the Dockerfile's COPY/ADD steps put into the image, from the tracked
    files of this checkout (what a clean clone builds; ``extra``: files made later, such as a
    benchmark's output) minus what .dockerignore excludes."""
    steps = _dockerfile() if steps is None else steps
    rules = _dockerignore()
    context = [p for p in [*_tracked(), *extra] if not _ignored(p, rules)]
    workdir, files = "/", set()
    for instruction, argument in steps:
        if instruction == "WORKDIR":
            workdir = argument if argument.startswith("/") else f"{workdir.rstrip('/')}/{argument}"
        if instruction not in ("COPY", "ADD"):
            continue
        args = _exec_form(argument) if argument.startswith("[") else shlex.split(argument)
        if any(a.startswith("--from") for a in args):
            continue  # another stage's files, not the context's
        *sources, dest = [a for a in args if not a.startswith("--")]
        into_folder = dest.endswith("/") or len(sources) > 1
        dest = posixpath.normpath(posixpath.join(workdir, dest))
        for source in sources:
            source = posixpath.normpath(source)
            under = [p for p in context if source == "." or p.startswith(source + "/")]
            if under:  # a folder: its contents go into dest
                for p in under:
                    files.add(posixpath.join(dest, posixpath.relpath(p, source)))
                continue
            matched = [p for p in context if fnmatch.fnmatchcase(p, source)]
            glob = any(c in source for c in "*?[")
            for p in matched:
                named = into_folder or glob
                files.add(posixpath.join(dest, posixpath.basename(p)) if named else dest)
    return files


def test_the_image_holds_everything_the_server_and_the_studies_read() -> None:
    from backend.settings import REPO_ROOT, Settings

    files = image_files()
    app = "/app"
    # the packages pip installs (pyproject's include patterns), README for its metadata
    project = tomllib.loads((REPO / "pyproject.toml").read_text())
    for pattern in project["tool"]["setuptools"]["packages"]["find"]["include"]:
        package = pattern.rstrip("*")
        assert f"{app}/{package}/__init__.py" in files, f"{package}/ is not in the image"
    for name in ("pyproject.toml", "README.md", "ugarl/main.py", "backend/migrations/env.py"):
        assert f"{app}/{name}" in files, name
    assert not any("__pycache__" in f or f.startswith(f"{app}/.venv") for f in files)
    # every folder the server's settings default to inside the source tree (the UI, the
    # studies), with every file it holds; the data folder is a volume
    defaults = Settings()
    for name in ("frontend_dir", "studies_dir"):
        folder = getattr(defaults, name).relative_to(REPO_ROOT).as_posix()
        tracked = [p for p in _tracked() if p.startswith(folder + "/")]
        assert tracked, name
        lost = [p for p in tracked if f"{app}/{p}" not in files]
        assert not lost, f"{name}: {lost} not in the image"
    # the files the studies name (a claim's benchmark data, written when the benchmark runs),
    # read when a study is computed
    named = [
        m.group(1)
        for study in sorted((REPO / "studies").glob("*.toml"))
        for m in re.finditer(r'(?m)^\s*bench\s*=\s*"([^"]+)"', study.read_text())
    ]
    assert named
    with_them = image_files(extra=tuple(named))
    lost = [n for n in named if f"{app}/{n}" not in with_them]
    assert not lost, f"the studies name {lost}, which the image would not hold"


def test_the_image_bakes_the_code_version_in_from_the_compose_build() -> None:
    from worker.contract.version import ENV_VAR

    steps = _dockerfile()
    assert ("ARG", ENV_VAR) in steps
    assert ("ENV", f"{ENV_VAR}=${ENV_VAR}") in steps
    (check,) = [a for i, a in steps if i == "RUN" and a.startswith(f'test -n "${ENV_VAR}"')]
    assert "exit 1" in check  # an image without its code version is not built
    order = [i for i, _ in steps]
    assert order.index("ARG") > max(k for k, (i, _) in enumerate(steps) if i == "COPY")
    services = _compose()["services"]
    for name in UGARL_SERVICES:
        build = services[name]["build"]
        assert build["context"] == "." and build["args"][ENV_VAR] == f"${{{ENV_VAR}:-}}", name
    readme = (REPO / "README.md").read_text()
    deploy = readme[readme.index("## Deploy") :]
    assert f"{ENV_VAR}=$(git describe --always --dirty --abbrev=12) docker compose" in deploy


def test_the_file_list_follows_copy_and_dockerignore() -> None:
    steps = [("WORKDIR", "/app"), ("COPY", "studies studies"), ("COPY", "pyproject.toml ./")]
    files = image_files(steps)
    assert "/app/studies/paper.toml" in files and "/app/pyproject.toml" in files
    assert not any(f.startswith("/app/worker/") for f in files)
    rules = [(False, "**/__pycache__"), (False, "docs"), (True, "docs/api.md")]
    assert _ignored("worker/core/__pycache__/x.pyc", rules)
    assert _ignored("docs/architecture.md", rules) and not _ignored("docs/api.md", rules)
    assert not _ignored("worker/core/train.py", rules)
