"""Config loading: TOML files into frozen, keyword-only dataclasses.

Every config class in cvarl is a ``@dataclass(frozen=True, kw_only=True)`` that validates
its ranges in ``__post_init__``. :func:`from_mapping` builds one from a mapping: it rejects
unknown keys and names missing required ones by their dotted name, checks every value
against its field's type hint before the class sees it, and recurses into fields whose
type is itself a dataclass (or a tuple of dataclasses, TOML's ``[[array]]`` tables).

Type hints understood: ``int``, ``float`` (a TOML integer is converted; nan and inf are
refused), ``str``, ``bool`` (never an int: ``true`` is not 1), unions such as
``int | None``, ``tuple[T, ...]`` and ``tuple[T1, T2]`` (from TOML arrays), ``Mapping[str,
T]`` and ``dict[str, T]`` (from tables), ``Any``, nested dataclasses and other classes
(by ``isinstance``). A mismatch raises :class:`~cvarl.shared.errors.ConfigError` as
``"<dotted.key>: expected <T>, got <value>"``.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

from cvarl.shared.errors import ConfigError

__all__ = ["check_value", "describe_type", "from_mapping", "load_toml", "to_mapping"]

T = TypeVar("T")

_SCALARS: dict[type, str] = {bool: "bool", int: "int", float: "float", str: "str"}


def describe_type(hint: Any) -> str:
    """Name a type hint the way config errors say it, e.g. ``a list of float``."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint in _SCALARS:
        return _SCALARS[hint]
    if hint is Any:
        return "any value"
    if dataclasses.is_dataclass(hint):
        return "a table"
    if origin in (typing.Union, types.UnionType):
        arms = [describe_type(arm) for arm in args if arm is not type(None)]
        optional = " (or leave the key out)" if type(None) in args else ""
        return " or ".join(arms) + optional
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {describe_type(args[0])}"
        return f"a list [{', '.join(describe_type(arm) for arm in args)}]"
    if origin in (Mapping, dict):
        return f"a table of {describe_type(args[1])}" if args else "a table"
    return getattr(hint, "__name__", repr(hint))


def _mismatch(key: str, hint: Any, value: Any) -> ConfigError:
    return ConfigError(f"{key}: expected {describe_type(hint)}, got {value!r}")


def check_value(hint: Any, value: Any, key: str) -> Any:
    """Check ``value`` against a type hint and return it in the field's form.

    Lists become tuples, TOML integers in float fields become floats, nested tables become
    their dataclasses.

    Args:
        hint: The field's resolved type hint.
        value: The value read from the file.
        key: The value's dotted key, for error messages.

    Returns:
        The value, converted.

    Raises:
        ConfigError: ``"<key>: expected <T>, got <value>"`` on a mismatch.
    """
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is Any:
        return value
    if dataclasses.is_dataclass(hint):
        if not isinstance(value, Mapping):
            raise _mismatch(key, hint, value)
        return from_mapping(hint, value, prefix=f"{key}.")
    if origin in (typing.Union, types.UnionType):
        for arm in args:
            try:
                return check_value(arm, value, key)
            except ConfigError as err:
                if not str(err).startswith(f"{key}: expected "):
                    raise  # a nested key of a matching arm was wrong: report that one
        raise _mismatch(key, hint, value)
    if origin is tuple:
        return _check_tuple(hint, args, value, key)
    if origin in (Mapping, dict):
        return _check_table(hint, args, value, key)
    if hint is type(None):
        if value is not None:
            raise _mismatch(key, hint, value)
        return value
    return _check_scalar(hint, value, key)


def _check_scalar(hint: Any, value: Any, key: str) -> Any:
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise _mismatch(key, hint, value)
        try:
            converted = float(value)
        except OverflowError:
            converted = math.inf
        if not math.isfinite(converted):
            raise ConfigError(f"{key}: expected a finite float, got {value!r}")
        return converted
    if hint is int and isinstance(value, bool):
        raise _mismatch(key, hint, value)
    if isinstance(hint, type) and not isinstance(value, hint):
        raise _mismatch(key, hint, value)
    return value


def _check_tuple(hint: Any, args: tuple[Any, ...], value: Any, key: str) -> tuple[Any, ...]:
    if not isinstance(value, list | tuple):
        raise _mismatch(key, hint, value)
    if len(args) == 2 and args[1] is Ellipsis:
        arms = (args[0],) * len(value)
    elif not args:
        arms = (Any,) * len(value)
    elif len(value) != len(args):
        raise ConfigError(
            f"{key}: expected {describe_type(hint)} ({len(args)} items), got {value!r}"
        )
    else:
        arms = args
    return tuple(
        check_value(arm, item, f"{key}[{i}]")
        for i, (arm, item) in enumerate(zip(arms, value, strict=True))
    )


def _check_table(hint: Any, args: tuple[Any, ...], value: Any, key: str) -> dict[str, Any]:
    if not isinstance(value, Mapping):
        raise _mismatch(key, hint, value)
    key_hint, value_hint = args if args else (str, Any)
    table = {}
    for name, item in value.items():
        check_value(key_hint, name, f"{key} key")
        table[name] = check_value(value_hint, item, f"{key}.{name}")
    return table


def _required(field: dataclasses.Field[Any]) -> bool:
    return field.default is dataclasses.MISSING and field.default_factory is dataclasses.MISSING


def from_mapping(cls: type[T], data: Mapping[str, Any], *, prefix: str = "") -> T:
    """Build the dataclass ``cls`` from a mapping, checking keys and value types.

    Args:
        cls: A dataclass type; nested dataclass fields are filled from nested tables.
        data: Keys are field names.
        prefix: Dotted path of ``data`` in the file (ending in ``.``), for error messages.

    Returns:
        An instance of ``cls``.

    Raises:
        ConfigError: On an unknown key, a missing required key, a value of the wrong type,
            or a value the class's own checks refuse; the message names the dotted key.
    """
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"from_mapping: {cls!r} is not a dataclass")
    if not isinstance(data, Mapping):
        raise ConfigError(f"{prefix.rstrip('.') or cls.__name__}: expected a table, got {data!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(str(k) for k in data if k not in fields)
    if unknown:
        keys = ", ".join(prefix + k for k in unknown)
        raise ConfigError(f"unknown config key(s) {keys}; expected some of {sorted(fields)}")
    missing = [prefix + name for name, f in fields.items() if _required(f) and name not in data]
    if missing:
        raise ConfigError(f"{', '.join(missing)}: required key missing")
    values = {name: check_value(hints[name], value, prefix + name) for name, value in data.items()}
    try:
        return cls(**values)
    except ConfigError as err:
        if not prefix or prefix.rstrip(".") in str(err):
            raise
        # A class nested in several places (the Shoot task's easy and default starts)
        # cannot know where it is: name its table.
        raise ConfigError(f"{prefix.rstrip('.')}: {err}") from err
    except (TypeError, ValueError) as err:
        message = str(err)
        if not (prefix and message.startswith(prefix)):
            message = f"{prefix.rstrip('.') or cls.__name__}: {message}"
        raise ConfigError(message) from err


def load_toml(path: str | Path, cls: type[T]) -> T:
    """Load a TOML file into the config dataclass ``cls``.

    Args:
        path: The TOML file.
        cls: The config dataclass to build.

    Returns:
        The validated config.

    Raises:
        ConfigError: If the file cannot be read, is not valid TOML, or holds unknown,
            missing, mistyped or invalid keys.
    """
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"{path}: cannot read the config: {err}") from err
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from err
    return from_mapping(cls, data)


def to_mapping(config: object) -> dict[str, Any]:
    """Return a config dataclass as plain nested dicts (for logging and run folders)."""
    if not dataclasses.is_dataclass(config) or isinstance(config, type):
        raise TypeError(f"to_mapping: expected a dataclass instance, got {config!r}")
    return dataclasses.asdict(config)
