"""Small helpers for validating plain YAML data with field-path error messages.

Every check appends to an error list instead of raising, so a user sees all problems of a file at
once, each with its path (``waypoints[3].landmark.gsd_m_px``).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import yaml

from streetnavd.errors import FieldError, InputError


class _UniqueKeyLoader(yaml.SafeLoader):
    """SafeLoader that refuses duplicate mapping keys (PyYAML silently keeps the last one)."""


def _construct_mapping(loader: _UniqueKeyLoader, node: yaml.MappingNode, deep: bool = False) -> dict:
    seen: dict[Any, yaml.Node] = {}
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        try:
            hash(key)
        except TypeError:  # "{a: 1}: x" or "? [1, 2]": PyYAML itself would raise a bare TypeError
            raise yaml.constructor.ConstructorError(
                "while constructing a mapping", node.start_mark, f"found unhashable key {key!r}", key_node.start_mark
            ) from None
        if key in seen:
            raise yaml.constructor.ConstructorError(
                "while constructing a mapping", node.start_mark, f"found duplicate key {key!r}", key_node.start_mark
            )
        seen[key] = key_node
    return loader.construct_mapping(node, deep=deep)


_UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)


def load_yaml_file(path: Path) -> Any:
    """Read a YAML file; I/O and syntax problems become an :class:`InputError` naming the file."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read: {exc}") from None
    try:
        return yaml.load(text, Loader=_UniqueKeyLoader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        if mark is not None:  # name the file and the place, not pyyaml's "<unicode string>"
            what = " ".join(str(x) for x in (getattr(exc, "context", None), getattr(exc, "problem", None)) if x)
            raise InputError(f"{path}:{mark.line + 1}:{mark.column + 1}: not valid YAML: {what}") from None
        raise InputError(f"{path}: not valid YAML: {exc}") from None


class Checker:
    """Collects :class:`FieldError` s for one source file."""

    def __init__(self, source: str):
        self.source = source
        self.errors: list[FieldError] = []

    def error(self, path: str, message: str) -> None:
        self.errors.append(FieldError(path, message, self.source))

    def mapping(self, value: Any, path: str, required: set[str], optional: set[str]) -> dict | None:
        if not isinstance(value, dict):
            self.error(path, f"must be a mapping, got {_type_name(value)}")
            return None
        for key in value:
            if not isinstance(key, str):
                self.error(path, f"keys must be strings, got {key!r}")
            elif key not in required and key not in optional:
                known = ", ".join(sorted(required | optional))
                self.error(_join(path, key), f"unknown key (known: {known})")
        for key in sorted(required):
            if key not in value:
                self.error(_join(path, key), "is required")
        return value

    def number(
        self,
        value: Any,
        path: str,
        *,
        positive: bool = False,
        non_negative: bool = False,
        minimum: float | None = None,
        maximum: float | None = None,
    ) -> float | None:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.error(path, f"must be a number, got {_type_name(value)} {value!r}")
            return None
        v = float(value)
        if not math.isfinite(v):
            self.error(path, f"must be finite, got {value!r}")
            return None
        if positive and v <= 0:
            self.error(path, f"must be positive, got {value!r}")
            return None
        if non_negative and v < 0:
            self.error(path, f"must not be negative, got {value!r}")
            return None
        if minimum is not None and v < minimum:
            self.error(path, f"must be at least {minimum}, got {value!r}")
            return None
        if maximum is not None and v > maximum:
            self.error(path, f"must be at most {maximum}, got {value!r}")
            return None
        return v

    def string(self, value: Any, path: str, *, choices: tuple[str, ...] | None = None) -> str | None:
        if not isinstance(value, str) or not value.strip():
            self.error(path, f"must be a non-empty string, got {_type_name(value)} {value!r}")
            return None
        if choices is not None and value not in choices:
            self.error(path, f"must be one of {', '.join(choices)}, got {value!r}")
            return None
        return value

    def boolean(self, value: Any, path: str) -> bool | None:
        if not isinstance(value, bool):
            self.error(path, f"must be true or false, got {_type_name(value)} {value!r}")
            return None
        return value


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _type_name(value: Any) -> str:
    if value is None:
        return "nothing"
    return {dict: "a mapping", list: "a list", str: "a string", bool: "a boolean", int: "a number",
            float: "a number"}.get(type(value), type(value).__name__)
