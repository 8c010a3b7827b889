"""`model/` is the symbolic side of the pipeline: domain-free (it imports no world, env or
anything further down) and acyclic. `worlds/` is acyclic too (the track loader once looped
track -> track_io -> raceline -> track). Imports inside functions count."""

from __future__ import annotations

import ast
import importlib
import pkgutil
from pathlib import Path

import pytest

import asrl_cli

PACKAGE = Path(asrl_cli.__file__).parent
DOWNSTREAM = ("worlds", "envs", "behaviours", "safety", "rl", "evaluation", "commands", "cli")


def modules_of(package: str) -> list[str]:
    pkg = importlib.import_module(f"asrl_cli.{package}")
    return [
        f"asrl_cli.{package}",
        *(m.name for m in pkgutil.iter_modules(pkg.__path__, f"{pkg.__name__}.")),
    ]


def imports_of(module: str) -> set[str]:
    """Every asrl_cli module a module imports, at any depth of its code."""
    path = PACKAGE.parent / (module.replace(".", "/") + ".py")
    if not path.is_file():
        path = PACKAGE.parent / module.replace(".", "/") / "__init__.py"
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.startswith("asrl_cli")}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module.startswith("asrl_cli"):
                found.add(node.module)
                found |= {f"{node.module}.{a.name}" for a in node.names}
    return found


def cycle_in(package: str) -> list[str] | None:
    """A cycle among a package's modules (as a path), or None."""
    names = set(modules_of(package))
    graph = {m: sorted(i for i in imports_of(m) if i in names and i != m) for m in names}
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for n in graph[m]:
            if state.get(n) == 1:
                return stack[stack.index(n) :] + [n]
            if n not in state and (found := visit(n)):
                return found
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(names):
        if m not in state and (found := visit(m)):
            return found
    return None


@pytest.mark.parametrize("module", modules_of("model"))
def test_model_imports_no_world_env_or_later_stage(module: str) -> None:
    importlib.import_module(module)
    later = sorted(i for i in imports_of(module) if i.split(".")[1] in DOWNSTREAM)
    assert not later, f"{module} imports {later}"


@pytest.mark.parametrize("package", ["model", "worlds", "envs", "commands"])
def test_package_has_no_import_cycle(package: str) -> None:
    assert cycle_in(package) is None, " -> ".join(cycle_in(package))


def test_the_cycle_finder_finds_a_cycle(monkeypatch) -> None:
    graph = {"asrl_cli.model.a": {"asrl_cli.model.b"}, "asrl_cli.model.b": {"asrl_cli.model.a"}}
    monkeypatch.setitem(globals(), "modules_of", lambda p: list(graph))
    monkeypatch.setitem(globals(), "imports_of", lambda m: graph[m])
    assert cycle_in("model") in (
        ["asrl_cli.model.a", "asrl_cli.model.b", "asrl_cli.model.a"],
        ["asrl_cli.model.b", "asrl_cli.model.a", "asrl_cli.model.b"],
    )
