"""The package layout: imports point one way through the layers (design, then search and the
runtime, then tasks, then what reads a run, then the commands), ``fem_jax`` never imports
``pdns_jax``, and the flat layout's module paths still import, with a warning."""

import ast
import importlib
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parent.parent

# What each layer of pdns_jax may import (of pdns_jax); the top-level modules (the commands,
# the package itself) may import anything.
ALLOWED = {
    "design": {"design"},
    "search": {"design", "search"},
    "runtime": {"design", "runtime"},
    "tasks": {"design", "search", "runtime", "tasks"},
    "analysis": {"design", "search", "runtime", "tasks", "analysis"},
}


def imported_modules(path: Path) -> set[str]:
    """Every absolute module an ``import`` or ``from ... import`` in ``path`` names (at any
    depth: imports inside functions count); ``from pkg import name`` counts ``pkg.name``."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{a.name}" for a in node.names)
    return names


def layer(module: str) -> str | None:
    """The layer of a ``pdns_jax`` module path (None for the top-level modules)."""
    parts = module.split(".")
    return parts[1] if len(parts) > 2 and parts[1] in ALLOWED else None


def violations(root: Path) -> list[str]:
    """Arrows that point back up (or into ``pdns_jax`` from ``fem_jax``) under ``root``."""
    found = []
    for path in sorted(root.glob("fem_jax/**/*.py")):
        for name in imported_modules(path):
            if name.split(".")[0] == "pdns_jax":
                found.append(f"{path.relative_to(root)} imports {name}")
    for path in sorted(root.glob("pdns_jax/**/*.py")):
        rel = path.relative_to(root).with_suffix("")
        here = layer(".".join(rel.parts))
        if here is None:
            continue
        for name in imported_modules(path):
            if name.split(".")[0] != "pdns_jax":
                continue
            there = name.split(".")[1] if "." in name else None
            if there in ALLOWED and there not in ALLOWED[here]:
                found.append(f"{path.relative_to(root)} ({here}) imports {name} ({there})")
    return sorted(found)


def test_imports_point_one_way():
    assert violations(ROOT) == []


def test_a_layer_importing_upwards_is_found(tmp_path):
    """The check can fail: a design module importing the search, a search module importing a
    task, and fem_jax importing pdns_jax are each named; a design module importing the design
    space and a command importing everything are not."""
    files = {
        "pdns_jax/design/a.py": "from pdns_jax.design.graph import adjacency\n"
                                "def f():\n    from pdns_jax.search import engine\n",
        "pdns_jax/search/b.py": "import pdns_jax.tasks.grasp\n",
        "pdns_jax/run.py": "from pdns_jax.analysis import plot\nimport pdns_jax.tasks\n",
        "fem_jax/c.py": "from pdns_jax import config\n",
    }
    for rel, text in files.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    found = violations(tmp_path)
    assert found == ["fem_jax/c.py imports pdns_jax", "fem_jax/c.py imports pdns_jax.config",
                     "pdns_jax/design/a.py (design) imports pdns_jax.search (search)",
                     "pdns_jax/design/a.py (design) imports pdns_jax.search.engine (search)",
                     "pdns_jax/search/b.py (search) imports pdns_jax.tasks.grasp (tasks)"]


def test_no_module_uses_a_flat_layout_path():
    from pdns_jax._moved import MOVED

    old = {f"pdns_jax.{m}" for m in MOVED}
    for path in sorted(ROOT.glob("pdns_jax/**/*.py")) + sorted(ROOT.glob("tests/**/*.py")):
        if path.name in ("_moved.py", "test_layout.py"):
            continue
        assert not imported_modules(path) & old, path


@pytest.mark.parametrize("old, new", [("engine", "search.engine"), ("config", "runtime.config"),
                                      ("genotype", "design.genotype"),
                                      ("studies", "analysis.studies")])
def test_flat_layout_paths_import_the_same_module_with_a_warning(old, new):
    module = importlib.import_module(f"pdns_jax.{new}")
    sys.modules.pop(f"pdns_jax.{old}", None)  # a fresh import of the old path
    with pytest.warns(DeprecationWarning, match=f"pdns_jax.{old} has moved to pdns_jax.{new}"):
        assert importlib.import_module(f"pdns_jax.{old}") is module


def test_public_api_and_commands_are_where_the_readme_puts_them():
    from pdns_jax import adjacency, competition_fitness
    from pdns_jax.design.graph import adjacency as adjacency_new
    from pdns_jax.search.competition import competition_fitness as fitness_new

    assert adjacency is adjacency_new and competition_fitness is fitness_new
    for command in ("run", "plot", "report", "export", "analyse"):
        assert callable(importlib.import_module(f"pdns_jax.{command}").main), command
