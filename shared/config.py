"""Config loading: TOML files into frozen, keyword-only dataclasses.

Every config class in cvarl is a ``@dataclass(frozen=True, kw_only=True)`` that validates
itself in ``__post_init__``. :func:`from_mapping` builds one from a mapping, recursing into
fields whose type is itself a dataclass, and rejects unknown keys by their dotted name.
"""

from __future__ import annotations

import dataclasses
import tomllib
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

from cvarl.shared.errors import ConfigError

__all__ = ["from_mapping", "load_toml", "to_mapping"]

T = TypeVar("T")


def from_mapping(cls: type[T], data: Mapping[str, Any], *, prefix: str = "") -> T:
    """Build the dataclass ``cls`` from a mapping, rejecting unknown keys.

    Args:
        cls: A dataclass type; nested dataclass fields are filled from nested tables.
        data: Keys are field names.
        prefix: Dotted path of ``data`` in the file, for error messages.

    Returns:
        An instance of ``cls``.

    Raises:
        ConfigError: On an unknown key, or a nested value that is not a table.
    """
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"from_mapping: {cls!r} is not a dataclass")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        keys = ", ".join(prefix + k for k in unknown)
        raise ConfigError(f"unknown config key(s) {keys}; expected some of {sorted(fields)}")
    values: dict[str, Any] = {}
    for name, value in data.items():
        field_type = hints[name]
        if dataclasses.is_dataclass(field_type):
            if not isinstance(value, Mapping):
                raise ConfigError(f"{prefix}{name}: expected a table, got {value!r}")
            value = from_mapping(field_type, value, prefix=f"{prefix}{name}.")
        elif isinstance(value, list):
            value = tuple(value)
        values[name] = value
    try:
        return cls(**values)
    except TypeError as err:
        raise ConfigError(f"{prefix or cls.__name__}: {err}") from err


def load_toml(path: str | Path, cls: type[T]) -> T:
    """Load a TOML file into the config dataclass ``cls``.

    Args:
        path: The TOML file.
        cls: The config dataclass to build.

    Returns:
        The validated config.

    Raises:
        ConfigError: If the file is not valid TOML or holds unknown or invalid keys.
    """
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from err
    return from_mapping(cls, data)


def to_mapping(config: object) -> dict[str, Any]:
    """Return a config dataclass as plain nested dicts (for logging and run folders)."""
    if not dataclasses.is_dataclass(config) or isinstance(config, type):
        raise TypeError(f"to_mapping: expected a dataclass instance, got {config!r}")
    return dataclasses.asdict(config)
