"""The layers' import rules, checked on the source: who may import whom, and no circles.

From the top down (docs/architecture.md, "Layers"); a module imports its own layer and the
layers listed for it, nothing else:

- ``ugarl``: the ``ugarl`` entry point; composes the worker's commands and the server's
  (``ugarl serve``, ``ugarl db``): anything below.
- ``backend``: the server; the contract, the study model and, inside the Ray task's function
  only, the client's one-run body (``worker.client.task``); never the learning core, the CLI
  or torch (a server process never loads torch).
- ``worker.cli``: the worker's commands; the client, the study, the core, the contract; never
  the server (``ugarl serve`` and ``ugarl db`` are ``ugarl``'s).
- ``worker.client``: the HTTP client; the study model, the core and the contract.
- ``worker.core``: the learning core; the contract only.
- ``worker.study``: the study model, statistics and report; torch-free, the contract only (the
  client reads a study over HTTP, the service from its database).
- ``worker.contract``: the wire contract, torch-free; no other ugarl layer.

Every import counts, also one inside a function or under ``TYPE_CHECKING``: an arrow is an
arrow whether it runs at import time or later.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
WORKER = REPO / "worker"

#: Each layer and the layers it may import (besides itself). Order: top to bottom.
MAY_IMPORT = {
    "ugarl": ("backend", "worker.cli", "worker.client", "worker.study", "worker.core",
              "worker.contract"),
    "backend": ("worker.client", "worker.study", "worker.contract"),
    "worker.cli": ("worker.client", "worker.study", "worker.core", "worker.contract"),
    "worker.client": ("worker.study", "worker.core", "worker.contract"),
    "worker.core": ("worker.contract",),
    "worker.study": ("worker.contract",),
    "worker.contract": (),
}  # fmt: skip
#: Third-party packages a layer must not load.
NEVER = {
    "backend": ("torch",),
    "worker.contract": ("torch",),
    "worker.study": ("torch", "httpx"),
}
#: backend may reach the client only here, inside a function (the Ray task's process).
BACKEND_CLIENT = {"backend/executors/ray.py": ("worker.client.task",)}


def _layer(module: str) -> str | None:
    """The layer of a dotted ugarl module name; None for third-party names."""
    for layer in sorted(MAY_IMPORT, key=len, reverse=True):
        if module == layer or module.startswith(layer + "."):
            return layer
    return None


def _source_files() -> list[Path]:
    return sorted(p for top in ("ugarl", "backend", "worker") for p in (REPO / top).rglob("*.py"))


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _resolve(path: Path, node: ast.ImportFrom) -> str:
    """The absolute module of a ``from`` import (relative ones resolved against ``path``)."""
    if node.level == 0:
        return node.module or ""
    package = _module_name(path).split(".")
    if path.name != "__init__.py":
        package.pop()
    base = package[: len(package) - (node.level - 1)]
    return ".".join([*base, node.module] if node.module else base)


def _import_nodes(path: Path) -> Iterator[tuple[str, list[str], bool]]:
    """(module, names taken from it or [] for ``import module``, inside a function)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    in_function: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            in_function.update(id(n) for n in ast.walk(node) if n is not node)
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, [], id(node) in in_function
        elif isinstance(node, ast.ImportFrom):
            yield _resolve(path, node), [a.name for a in node.names], id(node) in in_function


def _imports(path: Path) -> Iterator[tuple[str, bool]]:
    """(imported module or module.name, inside a function) for every import in ``path``."""
    for module, names, inside in _import_nodes(path):
        yield module, inside
        for name in names:
            yield f"{module}.{name}", inside


def _targets(module: str, names: list[str]) -> list[str]:
    """The modules one import names: ``from worker import core`` names ``worker.core``."""
    if module in ("worker", "") and names:
        return [f"{module}.{n}".lstrip(".") for n in names]
    return [module]


def _violations() -> list[str]:
    bad = []
    for path in _source_files():
        rel = path.relative_to(REPO).as_posix()
        layer = _layer(_module_name(path))
        nodes = list(_import_nodes(path))
        if layer is None:  # the package marker worker/__init__.py: a docstring only
            bad += [f"{rel}: {m} (a package marker imports nothing)" for m, _, _ in nodes]
            continue
        allowed = {layer, *MAY_IMPORT[layer]}
        for module, names, inside in nodes:
            for name in _targets(module, names):
                target = _layer(name)
                top = name.split(".")[0]
                if target is None:
                    if top in NEVER.get(layer, ()):
                        bad.append(f"{rel}: {name} ({layer} never loads {top})")
                    continue
                if target not in allowed:
                    bad.append(f"{rel}: {name} ({layer} may not import {target})")
                elif layer == "backend" and target == "worker.client":
                    ok = BACKEND_CLIENT.get(rel, ())
                    if not inside or not any(name == m or name.startswith(m + ".") for m in ok):
                        bad.append(f"{rel}: {name} (backend reaches the client only in a "
                                   f"function of {sorted(BACKEND_CLIENT)})")  # fmt: skip
    return bad


@pytest.mark.slow
def test_every_import_points_down() -> None:
    assert _source_files()
    bad = _violations()
    assert not bad, "\n".join(bad)


def _graph() -> dict[str, set[str]]:
    """Module -> the ugarl modules it imports: ``from pkg import mod`` is an arrow to
    ``pkg.mod``, ``from pkg.mod import name`` and ``import pkg.mod`` to ``pkg.mod``."""
    files = {_module_name(p): p for p in _source_files()}
    graph: dict[str, set[str]] = {m: set() for m in files}
    for module, path in files.items():
        for target, names, _ in _import_nodes(path):
            found = {f"{target}.{n}" for n in names if f"{target}.{n}" in files}
            if len(found) < len(names) or not names:
                found.add(target)
            graph[module].update(t for t in found if t in files and t != module)
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


@pytest.mark.slow
def test_no_circle_between_modules() -> None:
    cycles = _cycles(_graph())
    assert not cycles, "\n".join(" <-> ".join(c) for c in cycles)


def test_the_checks_have_teeth() -> None:
    """A circle and an upward arrow are found when there is one."""
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []
    assert _layer("worker.core.train") == "worker.core"
    assert _layer("worker.contract") == "worker.contract"
    assert _layer("backend.app") == "backend"
    assert _layer("torch") is None
    assert "backend" not in MAY_IMPORT["worker.cli"]
    assert "worker.core" not in MAY_IMPORT["backend"]


@pytest.mark.parametrize("layer", sorted(MAY_IMPORT))
def test_every_layer_has_modules(layer: str) -> None:
    assert (REPO / layer.replace(".", "/")).is_dir(), layer


def test_no_flat_modules_left_in_worker() -> None:
    """Every worker module belongs to a layer: only the package marker sits at the top."""
    assert sorted(p.name for p in WORKER.glob("*.py")) == ["__init__.py"]
