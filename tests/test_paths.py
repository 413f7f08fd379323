"""Every repository path the text names exists: Markdown, docstrings and comments.

A path is a token that starts with one of the repository's top-level folders
(``worker/core/train.py``, ``docs/api.md``, ``bench/``) in any tracked Markdown file, in the
docstrings and comments of every tracked Python file, in the comments of the JavaScript
modules, and in the text of the build files (pyproject.toml, Makefile, Dockerfile,
docker-compose.yml). Inside ``docs/architecture.md``'s tables a module is also named relative
to its package (``core/collector.py``, ``storage/runs.py``); those resolve against ``worker/``
or ``backend/``. Patterns (``studies/*.toml``), placeholders (``docs/reproduction/<study>/``)
and the files a run writes (below) are not paths of the tree.
"""

from __future__ import annotations

import ast
import io
import re
import subprocess
import tokenize
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
TOP = ("backend", "bench", "docs", "examples", "frontend", "studies", "tests", "ugarl", "worker")
#: Packages a table of docs/architecture.md names its modules relative to.
RELATIVE = {
    **{p: "worker" for p in ("core", "client", "cli", "contract", "study")},
    **{p: "backend" for p in ("api", "storage", "schemas", "executors", "migrations")},
}
PATH = re.compile(rf"(?<![\w./-])((?:{'|'.join(TOP)})/[\w./-]*[\w/])")
RELATIVE_PATH = re.compile(rf"`((?:{'|'.join(RELATIVE)})/[\w./-]*\.py)`")
#: Written by runs, benchmarks or the report at run time, not kept in the tree.
RUN_TIME = (
    "docs/reproduction/",  # a study report's output folder (committed ones exist, others not yet)
    "tests/fixtures/",  # written by tests into tmp folders named like this
)
#: Names that look like paths but are not files of this tree, each with why.
NOT_PATHS = {
    "docs/reproduction": "the report's default output folder, made by `ugarl study report`",
}
BUILD_FILES = ("pyproject.toml", "Makefile", "Dockerfile", "docker-compose.yml", ".env.example")


def _tracked(*patterns: str) -> list[Path]:
    out = subprocess.run(
        ["git", "ls-files", "--", *patterns], cwd=REPO, capture_output=True, text=True, check=True
    ).stdout.split()
    return [REPO / p for p in out if (REPO / p).is_file()]


def _python_text(path: Path) -> str:
    """Docstrings and comments of one Python file."""
    source = path.read_text(encoding="utf-8")
    parts = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            doc = ast.get_docstring(node, clean=False)
            if doc:
                parts.append(doc)
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            parts.append(tok.string)
    return "\n".join(parts)


def _js_comments(path: Path) -> str:
    text = path.read_text(encoding="utf-8")
    return "\n".join(re.findall(r"//[^\n]*|/\*.*?\*/", text, flags=re.S))


def _texts() -> list[tuple[Path, str]]:
    texts = [(p, p.read_text(encoding="utf-8")) for p in _tracked("*.md")]
    texts += [(p, _python_text(p)) for p in _tracked("*.py")]
    texts += [(p, _js_comments(p)) for p in _tracked("frontend/*.js")]
    texts += [(REPO / f, (REPO / f).read_text(encoding="utf-8")) for f in BUILD_FILES]
    return texts


def _exists(name: str) -> bool:
    name = name.rstrip("/")
    return (REPO / name).exists() or name in NOT_PATHS


def _skipped(name: str) -> bool:
    # Gymnasium ids of the registered variants (``ugarl/FetchReach2D-v0``) are not paths.
    return name.startswith(RUN_TIME) or re.search(r"-v\d+$", name) is not None


def named_paths(text: str, where: Path) -> set[str]:
    """The repository paths ``text`` names (relative ones resolved)."""
    found = {m.group(1) for m in PATH.finditer(text)}
    if where.name == "architecture.md":
        found |= {f"{RELATIVE[m.group(1).split('/')[0]]}/{m.group(1)}"
                  for m in RELATIVE_PATH.finditer(text)}  # fmt: skip
    # a placeholder or a pattern continues with <, {, * or $ right after the match
    return {p for p in found if not re.search(rf"{re.escape(p)}[<{{*$]", text)}


DOTTED = re.compile(r"(?<![\w./-])((?:backend|ugarl|worker)(?:\.[A-Za-z_]\w*)+)")
#: A dotted token ending in one of these is a file name (``worker.py``), not a module.
SUFFIXES = {"py", "md", "js", "json", "toml", "csv", "txt", "yml", "db", "rrd", "lock", "log"}


def _module_file(dotted: str) -> Path | None:
    base = REPO / dotted.replace(".", "/")
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def _defines(path: Path, name: str) -> ast.AST | None:
    """The top-level definition of ``name`` in ``path`` (def, class, assignment, import)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    return _defined_in(tree.body, name)


def _defined_in(body: list[ast.stmt], name: str) -> ast.AST | None:
    for node in body:
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            if node.name == name:
                return node
        elif isinstance(node, ast.Assign | ast.AnnAssign | ast.AugAssign):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            for t in targets:
                for n in ast.walk(t):
                    if isinstance(n, ast.Name) and n.id == name:
                        return node
        elif isinstance(node, ast.Import | ast.ImportFrom):
            if any((a.asname or a.name.split(".")[0]) == name for a in node.names):
                return node
        elif isinstance(node, ast.If | ast.Try):  # TYPE_CHECKING, optional imports
            found = _defined_in(node.body + getattr(node, "orelse", []), name)
            if found is not None:
                return found
    return None


def dotted_exists(dotted: str) -> bool:
    """``worker.core.train.Trainer.run``: the longest module prefix exists and defines the
    next name (and, for a class, the one after it)."""
    parts = dotted.split(".")
    for k in range(len(parts), 0, -1):
        module = _module_file(".".join(parts[:k]))
        if module is None:
            continue
        rest = parts[k:]
        if not rest:
            return True
        node = _defines(module, rest[0])
        if node is None:
            return False
        if len(rest) > 1 and isinstance(node, ast.ClassDef):
            return _defined_in(node.body, rest[1]) is not None
        return True
    return False


def named_modules(text: str) -> set[str]:
    return {m.group(1).rstrip(".") for m in DOTTED.finditer(text)
            if m.group(1).rsplit(".", 1)[-1] not in SUFFIXES}  # fmt: skip


@pytest.mark.slow
def test_every_named_module_exists() -> None:
    missing = []
    for path, text in _texts():
        for name in sorted(named_modules(text)):
            if not dotted_exists(name):
                missing.append(f"{path.relative_to(REPO)}: {name}")
    assert not missing, "modules named but not in the tree:\n" + "\n".join(missing)


def test_a_stale_module_is_found() -> None:
    assert dotted_exists("worker.core.train") and dotted_exists("worker.core.train.train")
    assert dotted_exists("worker.client.claim.Worker.run_claim")
    assert not dotted_exists("worker.core.version")
    assert not dotted_exists("worker.core.train.no_such_name")
    assert not dotted_exists("worker.client.claim.Worker.no_such_method")
    assert named_modules("``worker.py`` and worker.core.train.") == {"worker.core.train"}


@pytest.mark.slow
def test_every_named_path_exists() -> None:
    missing = []
    for path, text in _texts():
        for name in sorted(named_paths(text, path)):
            if not _skipped(name) and not _exists(name):
                missing.append(f"{path.relative_to(REPO)}: {name}")
    assert not missing, "paths named but not in the tree:\n" + "\n".join(missing)


@pytest.mark.parametrize(
    ("text", "names"),
    [
        ("see `worker/core/train.py` and docs/api.md.", {"worker/core/train.py", "docs/api.md"}),
        ("``bench/bench_train.py --reps 3``", {"bench/bench_train.py"}),
        ("`studies/*.toml`, `docs/reproduction/<study>/`", set()),
        ("https://example.org/docs/x.md", set()),
        ("worker/core/train.py:train, tests/test_paths.py::test_x", {
            "worker/core/train.py", "tests/test_paths.py"}),
    ],
)  # fmt: skip
def test_what_counts_as_a_path(text: str, names: set[str]) -> None:
    assert named_paths(text, REPO / "README.md") == names


def test_a_stale_path_is_found() -> None:
    assert not _exists("worker/core/version.py")  # moved to worker/contract/version.py
    assert _exists("worker/contract/version.py") and _exists("docs/")
    rel = named_paths("| `core/collector.py` | x |", REPO / "docs" / "architecture.md")
    assert rel == {"worker/core/collector.py"}
