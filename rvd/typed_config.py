"""TOML into typed, frozen dataclasses, strictly; bounds declared beside the fields.

One loader for every configuration in the project (scenarios, training configs).
A config class is a frozen dataclass whose fields carry type hints from this set:
``bool``, ``int``, ``float`` (an int is accepted), ``str``, ``Literal[...]``,
``tuple[T, ...]``, ``tuple[T1, T2]``, ``dict[str, T]``, ``X | None``, or another config
dataclass (a TOML table).

A numeric field's range is declared once, beside it, with :func:`bounded`::

    tick_s: float = bounded(0.1, ge=0.01, le=1.0)

(field metadata ``{"bounds": Bounds(...)}``; a plain mapping ``{"bounds": {"ge": 0.01}}`` works
too, for packages that may not import rvd). A tuple's bounds hold for each item, a dict's for
each value; a subclass that only changes a field's default keeps the base class's bounds.
:func:`check_fields` is the one place they are checked: it also refuses NaN and infinities in
every float field, bounded or not, and values of the wrong type (a bool where a number is due).
The loader runs it on every table before the class is built, and each config class calls it
first thing in ``__post_init__``, so objects built in code are checked the same way. Checks
that involve more than one field stay in ``__post_init__`` and raise :class:`FieldError`.

Rejected, each with one line ``FILE: KEY: REASON``: unknown keys, wrong types (checked before
any conversion: ``"0.5"`` or ``true`` where a number is due), missing required fields, values out
of bounds or not finite (NaN, ``inf``), integers beyond 64 bits, a :class:`FieldError` from
``__post_init__`` (its ``field``, under the table's dotted prefix, is the key), TOML syntax
errors, and a file that is not UTF-8 or cannot be read.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
import tomllib
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin, get_type_hints

from rvd.errors import ConfigError

T = TypeVar("T")

_TYPE_NAMES = {bool: "a boolean", int: "an integer", float: "a number", str: "a string"}
_INT64_MIN, _INT64_MAX = -(2**63), 2**63 - 1


class FieldError(ValueError):
    """A config field's value is refused: ``field`` names it, ``reason`` says why.

    ``field`` is relative to the object that raises (``"tick_s"``, ``"priors.scales"``,
    ``"scales[2]"``); the loader puts the table's prefix before it. ``str(exc)`` is
    ``"field: reason"``. The loader also takes any other ``ValueError`` with string
    ``field`` and ``reason`` attributes this way (``sim`` may not import rvd and has its own).
    """

    def __init__(self, field: str, reason: str) -> None:
        self.field = field
        self.reason = reason
        super().__init__(f"{field}: {reason}")

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (self.field, self.reason))


@dataclasses.dataclass(frozen=True)
class Bounds:
    """A numeric field's range: ``ge``/``gt`` the lower end (closed/open), ``le``/``lt`` the upper."""

    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None

    def __post_init__(self) -> None:
        if (self.ge is not None and self.gt is not None) or (self.le is not None and self.lt is not None):
            raise TypeError(f"Bounds: give at most one lower (ge, gt) and one upper (le, lt) end, got {self}")
        ends = [e for e in (self.ge, self.gt, self.le, self.lt) if e is not None]
        if not ends or not all(isinstance(e, int | float) and math.isfinite(e) for e in ends):
            raise TypeError(f"Bounds: give finite numbers for at least one end, got {self}")
        lo, hi = self.lower, self.upper
        if lo is not None and hi is not None and lo > hi:
            raise TypeError(f"Bounds: lower end {lo} above upper end {hi}")

    @property
    def lower(self) -> float | None:
        return self.ge if self.ge is not None else self.gt

    @property
    def upper(self) -> float | None:
        return self.le if self.le is not None else self.lt

    def violation(self, value: float) -> str | None:
        """Why ``value`` is out of bounds, naming the end it passes (``"must be >= 0.01, got 0.0"``),
        or None when it is in. Ends are written as declared (``le=36_000`` reads ``36000``)."""
        if self.ge is not None and value < self.ge:
            return f"must be >= {self.ge!r}, got {value}"
        if self.gt is not None and value <= self.gt:
            return f"must be > {self.gt!r}, got {value}"
        if self.le is not None and value > self.le:
            return f"must be <= {self.le!r}, got {value}"
        if self.lt is not None and value >= self.lt:
            return f"must be < {self.lt!r}, got {value}"
        return None


def bounded(default: Any = dataclasses.MISSING, *, ge: float | None = None, gt: float | None = None,
            le: float | None = None, lt: float | None = None, default_factory: Any = dataclasses.MISSING,
            **field_kwargs: Any) -> Any:
    """A dataclass field with its :class:`Bounds` beside it: ``x: float = bounded(0.1, ge=0.01, le=1.0)``.

    Without ``default`` (or ``default_factory``) the field is required. Other keywords go to
    :func:`dataclasses.field`.
    """
    metadata = {**field_kwargs.pop("metadata", {}), "bounds": Bounds(ge=ge, gt=gt, le=le, lt=lt)}
    return dataclasses.field(default=default, default_factory=default_factory, metadata=metadata,
                             **field_kwargs)


def check_fields(obj: Any) -> None:
    """Check every numeric field of the config dataclass instance ``obj``; raise :class:`FieldError`.

    Refused: a value outside its field's bounds, NaN or an infinity in a float field, a value
    of the wrong type in a numeric field (a bool, a string). Call it first in ``__post_init__``.
    """
    _check_values(type(obj), {spec.name: getattr(obj, spec.name) for spec in _specs(type(obj))})


def field_bounds(cls: type) -> dict[str, Bounds]:
    """The bounds of each bounded field of the config class ``cls``, inherited ones included."""
    return {spec.name: spec.bounds for spec in _specs(cls) if spec.bounds is not None}


@dataclasses.dataclass(frozen=True)
class _Spec:
    """How to check one numeric field: ``number`` (float or int) of the value, of each item
    (``shape`` "items", a tuple) or of each value (``shape`` "values", a dict)."""

    name: str
    number: type
    shape: Literal["one", "items", "values"]
    optional: bool
    bounds: Bounds | None


@functools.cache
def _specs(cls: type) -> tuple[_Spec, ...]:
    hints = get_type_hints(cls)
    specs = []
    for f in dataclasses.fields(cls):
        bounds = _declared_bounds(cls, f.name)
        found = _numeric_shape(hints[f.name])
        if found is None:
            if bounds is not None:
                raise TypeError(f"{cls.__name__}.{f.name}: bounds on a field that is not a number")
            continue
        number, shape, optional = found
        specs.append(_Spec(f.name, number, shape, optional, bounds))
    return tuple(specs)


def _declared_bounds(cls: type, name: str) -> Bounds | None:
    """The field's bounds, from the nearest class in the MRO that declares some (a subclass that
    only gives the field a new default keeps its base's bounds)."""
    for klass in cls.__mro__:
        f = vars(klass).get("__dataclass_fields__", {}).get(name)
        raw = f.metadata.get("bounds") if f is not None else None
        if isinstance(raw, Bounds):
            return raw
        if isinstance(raw, Mapping):
            return Bounds(**raw)
        if raw is not None:
            raise TypeError(f"{klass.__name__}.{name}: bounds metadata must be a Bounds or a mapping, got {raw!r}")
    return None


def _numeric_shape(tp: Any) -> tuple[type, Literal["one", "items", "values"], bool] | None:
    optional = False
    if get_origin(tp) in (typing.Union, types.UnionType):
        options = [t for t in get_args(tp) if t is not type(None)]
        if len(options) != 1:
            return None
        tp, optional = options[0], True
    if tp in (float, int):
        return tp, "one", optional
    origin, args = get_origin(tp), get_args(tp)
    if origin is tuple:
        items = {a for a in args if a is not Ellipsis}
        if len(items) == 1 and (item := items.pop()) in (float, int):
            return item, "items", optional
    if origin in (dict, Mapping) and len(args) == 2 and args[1] in (float, int):
        return args[1], "values", optional
    return None


def _check_values(cls: type, values: Mapping[str, Any]) -> None:
    """Check the values given for ``cls``'s numeric fields (names not in ``values`` are skipped)."""
    for spec in _specs(cls):
        if spec.name not in values:
            continue
        value = values[spec.name]
        if value is None and spec.optional:
            continue
        if spec.shape == "items" and isinstance(value, tuple | list):
            for i, item in enumerate(value):
                _check_number(f"{spec.name}[{i}]", item, spec.number, spec.bounds)
        elif spec.shape == "values" and isinstance(value, Mapping):
            for k, item in value.items():
                _check_number(f"{spec.name}.{k}", item, spec.number, spec.bounds)
        elif spec.shape == "one":
            _check_number(spec.name, value, spec.number, spec.bounds)
        else:
            kind = "an array" if spec.shape == "items" else "a table"
            raise FieldError(spec.name, f"expected {kind}, got {_describe(value)}")


def _check_number(key: str, value: Any, number: type, bounds: Bounds | None, *, fit_int64: bool = True) -> None:
    """Refuse ``value`` for a field of type ``number`` (int or float): the type first, before any conversion
    (a string or a bool is never taken for a number), then NaN and infinities, the bounds, and (``fit_int64``)
    an integer beyond 64 bits (Python's, and so TOML's, integers are unbounded; numpy arrays' are not)."""
    if number is int:
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            raise FieldError(key, f"expected an integer, got {_describe(value)}")
    else:
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise FieldError(key, f"expected a number, got {_describe(value)}")
        if not math.isfinite(value):
            raise FieldError(key, f"must be a finite number, got {value}")
    reason = bounds.violation(value) if bounds is not None else None
    if reason is None and fit_int64 and number is int and not _INT64_MIN <= value <= _INT64_MAX:
        reason = f"must fit in a 64-bit integer, got {value}"
    if reason is not None:
        raise FieldError(key, reason)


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
    except UnicodeDecodeError as exc:
        raise ConfigError(str(path), "-", f"not UTF-8 text: byte {exc.start}: {exc.reason}") from None
    except OSError as exc:
        raise ConfigError(str(path), "-", f"cannot be read: {exc.strerror or exc}") from None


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
        # Bounds first, so __post_init__'s cross-field checks only ever see values in range.
        _check_values(cls, kwargs)
        return cls(**kwargs)
    except ConfigError:
        raise
    except (ValueError, TypeError) as exc:
        field_name, reason = getattr(exc, "field", None), getattr(exc, "reason", None)
        if isinstance(exc, ValueError) and isinstance(field_name, str) and isinstance(reason, str):
            raise ConfigError(file, _key(prefix, field_name), reason) from None
        # Every config class names its field with FieldError; anything else is reported at the table.
        raise ConfigError(file, prefix or "-", str(exc)) from None


def _describe(value: Any) -> str:
    if isinstance(value, bool):
        return f"boolean {value!r}"
    if isinstance(value, Mapping):
        return "a table"
    if isinstance(value, list):
        return "an array"
    return f"{type(value).__name__} {value!r}"


def _convert(tp: Any, value: Any, file: str, key: str) -> Any:
    """``value`` (from the file) as the field type ``tp``: a union, a Literal, a dataclass, a tuple,
    a mapping or a scalar, each checked by its own converter."""
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return _convert_union(tp, value, file, key)
    if origin is Literal:
        return _convert_literal(tp, value, file, key)
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, file, key)
    if origin is tuple:
        return _convert_tuple(tp, value, file, key)
    if origin in (dict, Mapping):
        _key_type, value_type = get_args(tp)
        if not isinstance(value, Mapping):
            raise ConfigError(file, key, f"expected a table, got {_describe(value)}")
        return {str(k): _convert(value_type, v, file, f"{key}.{k}") for k, v in value.items()}
    return _convert_scalar(tp, value, file, key)


def _convert_union(tp: Any, value: Any, file: str, key: str) -> Any:
    """None where the union allows it, else the first of its other types that ``value`` fits."""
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


def _convert_literal(tp: Any, value: Any, file: str, key: str) -> Any:
    allowed = get_args(tp)
    if value not in allowed or isinstance(value, bool) != isinstance(allowed[0], bool):
        choices = ", ".join(repr(a) for a in allowed)
        raise ConfigError(file, key, f"must be one of {choices}, got {_describe(value)}")
    return value


def _convert_tuple(tp: Any, value: Any, file: str, key: str) -> tuple:
    """An array as ``tuple[T, ...]`` (any length) or ``tuple[A, B, ...]`` (exactly that many)."""
    args = get_args(tp)
    if not isinstance(value, list):
        raise ConfigError(file, key, f"expected an array, got {_describe(value)}")
    if len(args) == 2 and args[1] is Ellipsis:
        return tuple(_convert(args[0], v, file, f"{key}[{i}]") for i, v in enumerate(value))
    if len(value) != len(args):
        raise ConfigError(file, key, f"expected an array of {len(args)} values, got {len(value)}")
    pairs = enumerate(zip(args, value, strict=True))
    return tuple(_convert(a, v, file, f"{key}[{i}]") for i, (a, v) in pairs)


def _convert_scalar(tp: Any, value: Any, file: str, key: str) -> Any:
    if tp in (float, int):
        # The same type and finiteness check as check_fields (a NaN never gets past the loader); the range,
        # the 64-bit one included, is checked with the field's bounds (_check_values), so that it is named.
        try:
            _check_number(key, value, tp, None, fit_int64=False)
        except FieldError as exc:
            raise ConfigError(file, exc.field, exc.reason) from None
        return float(value) if tp is float else value
    if tp in (bool, str):
        if type(value) is not tp:
            raise ConfigError(file, key, f"expected {_TYPE_NAMES[tp]}, got {_describe(value)}")
        return value
    if tp is Any:
        return value
    raise TypeError(f"typed_config: unsupported field type {tp!r} at {key}")


def check_range(name: str, value: float, lo: float | None = None, hi: float | None = None,
                *, lo_open: bool = False, hi_open: bool = False) -> None:
    """Raise :class:`FieldError` unless lo <= value <= hi (open ends where asked).

    Superseded by :func:`bounded` fields and :func:`check_fields`; kept for classes not yet
    converted (harness.recording). NaN and infinities are refused whatever the range (every
    comparison with NaN is false, so a range alone lets it through).
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise FieldError(name, f"expected a number, got {_describe(value)}")
    if not math.isfinite(value):
        raise FieldError(name, f"must be a finite number, got {value}")
    if lo is not None and (value <= lo if lo_open else value < lo):
        raise FieldError(name, f"must be {'>' if lo_open else '>='} {lo}, got {value}")
    if hi is not None and (value >= hi if hi_open else value > hi):
        raise FieldError(name, f"must be {'<' if hi_open else '<='} {hi}, got {value}")
