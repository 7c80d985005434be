"""Foxglove's own JavaScript, for the tests: the official JSON Schemas of ``@foxglove/schemas``
and ``@mcap/core``, the MCAP reader of the Foxglove app, run with node. Installed with ``npm ci``
(versions pinned by tests/foxglove_js/package-lock.json) once per test session."""

from __future__ import annotations

import json
import shutil
import subprocess
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import jsonschema

SOURCE = Path(__file__).resolve().parent / "foxglove_js"
FILES = ("package.json", "package-lock.json", "foxglove.mjs")


@dataclass(frozen=True)
class FoxgloveJs:
    """The installed packages and the script that runs them."""

    root: Path

    def _node(self, *args: str) -> Any:
        done = subprocess.run(
            ["node", str(self.root / "foxglove.mjs"), *args],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert done.returncode == 0, done.stderr
        return json.loads(done.stdout)

    def schema(self, name: str) -> dict[str, Any]:
        """The official JSON Schema of ``foxglove.<name>`` (a fresh copy)."""
        return json.loads(_schema_text(self.root, name))

    def validator(self, name: str) -> jsonschema.Draft202012Validator:
        """A validator of messages against the official schema of ``foxglove.<name>``."""
        return jsonschema.Draft202012Validator(self.schema(name))

    def read(self, path: Path) -> dict[str, Any]:
        """What @mcap/core reads from an MCAP file: ``channels`` (topic, messageEncoding,
        schemaName, schemaEncoding, and the schema text of foxglove.* ones), ``counts`` of
        messages per topic, and ``payloads`` of the foxglove.* channels, as text."""
        summary: dict[str, Any] = self._node("read", str(path))
        return summary


@cache
def _schema_text(root: Path, name: str) -> str:
    return json.dumps(FoxgloveJs(root)._node("schema", name))


def install(base: Path) -> FoxgloveJs:
    """The packages installed under ``base`` (once: later calls reuse them)."""
    root = base / "foxglove-js"
    done = root / "installed"
    if not done.exists():
        root.mkdir(exist_ok=True)
        for name in FILES:
            shutil.copy(SOURCE / name, root / name)
        npm = subprocess.run(
            ["npm", "ci", "--no-audit", "--no-fund", "--prefer-offline"],
            cwd=root, capture_output=True, text=True, timeout=300,
        )  # fmt: skip
        assert npm.returncode == 0, npm.stderr
        done.touch()
    return FoxgloveJs(root)
