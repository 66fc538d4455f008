"""TOML into typed, frozen dataclasses, strictly.

One loader for every configuration in the project (scenarios, training configs).
A config class is a frozen dataclass whose fields carry type hints from this set:
``bool``, ``int``, ``float`` (an int is accepted), ``str``, ``Literal[...]``,
``tuple[T, ...]``, ``tuple[T1, T2]``, ``dict[str, T]``, ``X | None``, or another config
dataclass (a TOML table). Range checks live in the class's ``__post_init__`` and raise
``ValueError``; the loader turns that into a :class:`~rvd.errors.ConfigError` naming
the file and the key.

Rejected, each with one line ``FILE: KEY: REASON``: unknown keys, wrong types,
missing required fields, out-of-range values (from ``__post_init__``) and TOML syntax
errors.
"""

from __future__ import annotations

import dataclasses
import tomllib
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin, get_type_hints

from rvd.errors import ConfigError

T = TypeVar("T")

_TYPE_NAMES = {bool: "a boolean", int: "an integer", float: "a number", str: "a string"}


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file; a missing file or a syntax error is a ConfigError naming the file."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(str(path), "-", "file not found") from None
    except IsADirectoryError:
        raise ConfigError(str(path), "-", "is a directory, not a TOML file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(path), "-", f"not valid TOML: {exc}") from None


def from_dict(cls: type[T], data: Mapping[str, Any], *, file: str = "<config>", prefix: str = "") -> T:
    """Build the config dataclass ``cls`` from a mapping, strictly (see the module docstring)."""
    return _build(cls, data, file, prefix)


def load(cls: type[T], path: str | Path) -> T:
    """Load ``cls`` from the TOML file at ``path``."""
    return from_dict(cls, load_toml(path), file=str(path))


def to_dict(obj: Any) -> dict[str, Any]:
    """The config as plain data (``dataclasses.asdict`` with tuples as lists), TOML/JSON-ready."""
    return _plain(dataclasses.asdict(obj))


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items() if v is not None}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


def _key(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name


def _build(cls: type[T], data: Any, file: str, prefix: str) -> T:
    if not isinstance(data, Mapping):
        raise ConfigError(file, prefix or "-", f"expected a table, got {_describe(data)}")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        allowed = ", ".join(sorted(fields))
        raise ConfigError(file, _key(prefix, unknown[0]), f"unknown key (allowed: {allowed})")
    kwargs: dict[str, Any] = {}
    for name, field in fields.items():
        key = _key(prefix, name)
        if name in data:
            kwargs[name] = _convert(hints[name], data[name], file, key)
        elif field.default is dataclasses.MISSING and field.default_factory is dataclasses.MISSING:
            raise ConfigError(file, key, "required key is missing")
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (ValueError, TypeError) as exc:
        # __post_init__ messages start with the field name they concern ("speed_mps: ...").
        message = str(exc)
        head, sep, tail = message.partition(": ")
        if sep and head in fields:
            raise ConfigError(file, _key(prefix, head), tail) from None
        raise ConfigError(file, prefix or "-", message) from None


def _describe(value: Any) -> str:
    if isinstance(value, bool):
        return f"boolean {value!r}"
    if isinstance(value, Mapping):
        return "a table"
    if isinstance(value, list):
        return "an array"
    return f"{type(value).__name__} {value!r}"


def _convert(tp: Any, value: Any, file: str, key: str) -> Any:
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        options = get_args(tp)
        if value is None and type(None) in options:
            return None
        non_none = [t for t in options if t is not type(None)]
        if len(non_none) == 1:
            return _convert(non_none[0], value, file, key)
        for option in non_none:
            try:
                return _convert(option, value, file, key)
            except ConfigError:
                continue
        raise ConfigError(file, key, f"got {_describe(value)}, which fits none of {tp}")
    if origin is Literal:
        allowed = get_args(tp)
        if value not in allowed or isinstance(value, bool) != isinstance(allowed[0], bool):
            choices = ", ".join(repr(a) for a in allowed)
            raise ConfigError(file, key, f"must be one of {choices}, got {_describe(value)}")
        return value
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, file, key)
    if origin is tuple:
        args = get_args(tp)
        if not isinstance(value, list):
            raise ConfigError(file, key, f"expected an array, got {_describe(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, file, f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(file, key, f"expected an array of {len(args)} values, got {len(value)}")
        pairs = enumerate(zip(args, value, strict=True))
        return tuple(_convert(a, v, file, f"{key}[{i}]") for i, (a, v) in pairs)
    if origin in (dict, Mapping):
        _key_type, value_type = get_args(tp)
        if not isinstance(value, Mapping):
            raise ConfigError(file, key, f"expected a table, got {_describe(value)}")
        return {str(k): _convert(value_type, v, file, f"{key}.{k}") for k, v in value.items()}
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(file, key, f"expected a number, got {_describe(value)}")
        return float(value)
    if tp in (bool, int, str):
        if type(value) is not tp:
            raise ConfigError(file, key, f"expected {_TYPE_NAMES[tp]}, got {_describe(value)}")
        return value
    if tp is Any:
        return value
    raise TypeError(f"typed_config: unsupported field type {tp!r} at {key}")


def check_range(name: str, value: float, lo: float | None = None, hi: float | None = None,
                *, lo_open: bool = False, hi_open: bool = False) -> None:
    """Raise ``ValueError("name: ...")`` unless lo <= value <= hi (open ends where asked).

    For use in ``__post_init__``; the ``name: `` prefix lets the loader name the key.
    """
    if lo is not None and (value <= lo if lo_open else value < lo):
        raise ValueError(f"{name}: must be {'>' if lo_open else '>='} {lo}, got {value}")
    if hi is not None and (value >= hi if hi_open else value > hi):
        raise ValueError(f"{name}: must be {'<' if hi_open else '<='} {hi}, got {value}")
