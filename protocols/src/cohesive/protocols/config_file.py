"""TOML configuration files read into frozen msgspec structs, with one-line errors.

Shared by the scenario and rig formats: unknown keys, non-finite numbers and type errors each
become a ``ConfigError`` naming the file, the field and what is allowed.
"""

from __future__ import annotations

import math
import re
import tomllib
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any, TypeVar

import msgspec

from cohesive.protocols.errors import UserError

S = TypeVar("S", bound=msgspec.Struct)


class ConfigError(UserError):
    """A configuration file that cannot be used: names the file, the field and what is allowed."""

    def __init__(self, source: str, field: str, problem: str) -> None:
        self.source = source
        self.field = field
        self.problem = problem
        super().__init__(f"{source}: {field}: {problem}" if field else f"{source}: {problem}")


def read_config(path: str | Path, kind: type[S]) -> S:
    """Read and parse a TOML file into ``kind``. Raises ``ConfigError``."""
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(source, "", f"cannot read the file ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise ConfigError(source, "", "not a text file; expected UTF-8 TOML") from None
    return parse_config(text, kind, source)


def parse_config(text: str, kind: type[S], source: str) -> S:
    """Parse TOML text into ``kind``; ``source`` names it in errors. Raises ``ConfigError``."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(source, "", f"not valid TOML ({exc})") from None
    _check_keys(raw, kind, source, "")
    _check_finite(raw, source, "")
    try:
        return msgspec.convert(raw, type=kind)
    except msgspec.ValidationError as exc:
        field, problem = _split_validation_error(str(exc))
        if problem.startswith("invalid enum value"):
            problem += f"; allowed: {_choices(kind, field)}"
        raise ConfigError(source, field, problem) from None


def _choices(kind: type[msgspec.Struct], field: str) -> str:
    """The Literal values allowed at a dotted field path like ``robots[1].force_sign``."""
    annotation: Any = kind
    for part in re.sub(r"\[\d+\]", "", field).split("."):
        struct = _struct_type(annotation) or _list_item_struct(annotation)
        if struct is None:
            return "see the documentation"
        annotation = typing.get_type_hints(struct, include_extras=True)[part]
    return ", ".join(repr(value) for value in typing.get_args(annotation))


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _struct_type(annotation: Any) -> type[msgspec.Struct] | None:
    """The Struct type behind an annotation (unwrapping Annotated and Optional), if any."""
    if typing.get_origin(annotation) is Annotated:
        annotation = typing.get_args(annotation)[0]
    if isinstance(annotation, type) and issubclass(annotation, msgspec.Struct):
        return annotation
    return None


def _list_item_struct(annotation: Any) -> type[msgspec.Struct] | None:
    if typing.get_origin(annotation) is Annotated:
        annotation = typing.get_args(annotation)[0]
    if typing.get_origin(annotation) is list:
        return _struct_type(typing.get_args(annotation)[0])
    return None


def _check_keys(raw: Any, struct: type[msgspec.Struct], source: str, path: str) -> None:
    """Reject keys the schema does not know, listing the allowed ones."""
    if not isinstance(raw, Mapping):
        return
    hints = typing.get_type_hints(struct, include_extras=True)
    allowed = struct.__struct_fields__
    for key, value in raw.items():
        if key not in allowed:
            raise ConfigError(
                source, _join(path, key), f"unknown key; allowed here: {', '.join(allowed)}"
            )
        annotation = hints[key]
        if (inner := _struct_type(annotation)) is not None:
            _check_keys(value, inner, source, _join(path, key))
        elif (item := _list_item_struct(annotation)) is not None and isinstance(value, list):
            for index, element in enumerate(value):
                _check_keys(element, item, source, f"{_join(path, key)}[{index}]")


def _check_finite(raw: Any, source: str, path: str) -> None:
    """Reject inf and nan anywhere (TOML allows them; no physical field does)."""
    if isinstance(raw, float) and not math.isfinite(raw):
        raise ConfigError(source, path, f"{raw} is not allowed; every number must be finite")
    if isinstance(raw, Mapping):
        for key, value in raw.items():
            _check_finite(value, source, _join(path, key))
    elif isinstance(raw, Sequence) and not isinstance(raw, str):
        for index, value in enumerate(raw):
            _check_finite(value, source, f"{path}[{index}]")


_AT = re.compile(r"^(?P<problem>.*) - at `\$(?P<path>[^`]*)`$")


def _split_validation_error(message: str) -> tuple[str, str]:
    """Turn msgspec's "Expected `float` > 0.0 - at `$.dt`" into ("dt", "expected float > 0.0")."""
    match = _AT.match(message)
    problem, path = (match["problem"], match["path"]) if match else (message, "")
    problem = problem.replace("`", "")
    problem = problem[:1].lower() + problem[1:]
    return path.lstrip("."), problem
