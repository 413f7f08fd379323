"""The layers' import rules, checked on the source: who may import whom.

- ``worker.contract``: the wire contract, torch-free; imports no other ugarl layer.
- ``worker.core``: the learning core; never the HTTP client, the CLI or the service.
- ``worker.client``: the contract and the core, never the CLI or the service.
- ``worker.study``: the study model, statistics and report; torch-free, imports the contract
  only (the client reads a study over HTTP, the service from its database).
- ``worker.cli``: anything, but ``backend`` only inside a function (``ugarl serve``).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

WORKER = Path(__file__).resolve().parents[2] / "worker"

FORBIDDEN = {
    "contract": ("worker.core", "worker.client", "worker.cli", "backend", "torch"),
    "core": ("worker.client", "worker.cli", "backend"),
    "client": ("worker.cli", "backend"),
    "study": ("worker.core", "worker.client", "worker.cli", "backend", "torch", "httpx"),
}


def _imports(path: Path, top_level_only: bool = False) -> list[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    nodes = tree.body if top_level_only else ast.walk(tree)
    names = []
    for node in nodes:
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names += [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level > 0:
            names.append("<relative>")
    return names


def _modules(layer: str) -> list[Path]:
    return sorted((WORKER / layer).rglob("*.py"))


@pytest.mark.parametrize("layer", sorted(FORBIDDEN))
def test_layer_imports(layer: str) -> None:
    assert _modules(layer), f"worker/{layer} has no modules"
    bad = []
    for path in _modules(layer):
        for name in _imports(path):
            if name == "<relative>" or any(
                name == f or name.startswith(f + ".") for f in FORBIDDEN[layer]
            ):
                bad.append(f"{path.relative_to(WORKER.parent)}: {name}")
    assert not bad, "\n".join(bad)


def test_cli_imports_backend_only_inside_functions() -> None:
    paths = _modules("cli")
    assert paths
    bad = [
        f"{p.relative_to(WORKER.parent)}: {n}"
        for p in paths
        for n in _imports(p, top_level_only=True)
        if n == "backend" or n.startswith("backend.")
    ]
    assert not bad, "\n".join(bad)


def test_no_flat_modules_left_in_worker() -> None:
    """Every worker module belongs to a layer: only the package marker sits at the top."""
    assert sorted(p.name for p in WORKER.glob("*.py")) == ["__init__.py"]
