"""The commands' modules stand alone: none imports another command's module; what several
commands share lives in modules of its own, which are no command."""

from __future__ import annotations

import ast
import importlib.util
from pathlib import Path

import pytest

from cohesive.cli import COMMANDS

COMMAND_MODULES = {module for module, _ in COMMANDS.values()}


def _imported(module: str) -> set[str]:
    """Every module that ``module``'s source imports, at its top or inside a function."""
    spec = importlib.util.find_spec(module)
    assert spec is not None, module
    assert spec.origin is not None, module
    tree = ast.parse(Path(spec.origin).read_text(encoding="utf-8"))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
        elif isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
    return names


@pytest.mark.parametrize("module", sorted(COMMAND_MODULES))
def test_a_command_imports_no_other_command(module: str) -> None:
    others = (_imported(module) & COMMAND_MODULES) - {module}
    assert not others, f"{module} imports {', '.join(sorted(others))}"
