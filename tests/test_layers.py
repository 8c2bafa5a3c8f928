"""The house: every module imports only from its own layer or the layers below it, and no
library module imports the command line (``../shared/DESIGN.md``, "Layers")."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "sampo"

# bottom to top; a module may import from any layer at or below its own
LAYERS = [
    {"core"},
    {"engine", "metrics"},
    {"data"},
    {"tokenizer"},
    {"world"},
    {"control"},
    {"evaluation"},
    {"apps"},
    {"cli"},
]
RANK = {name: i for i, layer in enumerate(LAYERS) for name in layer}


def _package(module: str) -> str | None:
    parts = module.split(".")
    if parts[0] != "sampo" or len(parts) < 2:
        return None
    return parts[1]


def _imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), filename=str(path))
    out = []
    for node in ast.walk(tree):  # also the imports inside functions
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append((node.lineno, node.module))
    return out


def upward_imports(src: Path = SRC) -> list[str]:
    bad = []
    for path in sorted(src.rglob("*.py")):
        rel = path.relative_to(src)
        if len(rel.parts) < 2:
            continue  # sampo/__init__.py: the version only
        own = rel.parts[0]
        if own not in RANK:
            bad.append(f"{rel}: package {own!r} is in no layer")
            continue
        for line, module in _imports(path):
            target = _package(module)
            if target is None:
                continue
            if target not in RANK:
                bad.append(f"{rel}:{line}: imports {module}, which is in no layer")
            elif RANK[target] > RANK[own]:
                bad.append(f"{rel}:{line}: {own} imports {module} (layer {target} is above it)")
    return bad


def test_every_package_of_the_source_tree_has_a_layer():
    packages = {p.name for p in SRC.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    assert packages <= set(RANK), sorted(packages - set(RANK))


def test_no_module_imports_upward_through_the_layers():
    assert upward_imports() == []


def test_the_walk_finds_an_upward_import(tmp_path):
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "bad.py").write_text(
        "def f():\n    from sampo.cli.common import require\n"
    )
    (tmp_path / "world").mkdir()
    (tmp_path / "world" / "ok.py").write_text("from sampo.data.store import EpisodeStore\n")
    assert upward_imports(tmp_path) == [
        "data/bad.py:2: data imports sampo.cli.common (layer cli is above it)"
    ]


@pytest.mark.parametrize("name", ["data", "tokenizer", "train", "eval", "metrics", "quickstart"])
def test_every_command_group_registers(name):
    from sampo.cli import COMMAND_MODULES, build_parser

    assert name in COMMAND_MODULES
    build_parser()  # a group that fails to import raises here, never vanishes
