"""The strict TOML loader: every kind of error names the file and the key; bounds beside the fields."""

from __future__ import annotations

import math
import pickle
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import pytest

from rvd.errors import ConfigError
from rvd.typed_config import (
    Bounds,
    FieldError,
    bounded,
    check_fields,
    check_range,
    field_bounds,
    from_dict,
    load,
    to_dict,
)


@dataclass(frozen=True)
class Inner:
    rate_hz: float = bounded(20.0, gt=0.0)
    beams: tuple[int, ...] = bounded((0, 1), ge=0, lt=2)
    gains_db: dict[str, float] = bounded(default_factory=dict, ge=-10.0, le=10.0)  # noqa: RUF009
    offset_s: float = 0.0

    def __post_init__(self) -> None:
        check_fields(self)
        if self.offset_s * self.rate_hz >= 1.0:
            raise FieldError("offset_s", f"must be below one period, got {self.offset_s}")


@dataclass(frozen=True)
class Outer:
    name: str
    mode: Literal["a", "b"] = "a"
    count: int = bounded(1, ge=1, le=8)
    enabled: bool = True
    maybe: float | None = None
    inner: Inner = field(default_factory=Inner)

    def __post_init__(self) -> None:
        check_fields(self)
        if self.mode == "b" and self.inner.rate_hz > 100.0:
            raise FieldError("inner.rate_hz", "must be <= 100 in mode 'b'")


def test_valid_config_and_round_trip() -> None:
    cfg = from_dict(Outer, {"name": "x", "mode": "b", "count": 3, "inner": {"rate_hz": 10, "beams": [1]}})
    assert cfg == Outer("x", "b", 3, True, None, Inner(10.0, (1,)))
    assert isinstance(cfg.inner.rate_hz, float)
    assert from_dict(Outer, to_dict(cfg)) == cfg


@pytest.mark.parametrize(("data", "message"), [
    ({"name": "x", "colour": 1}, r"f.toml: colour: unknown key"),
    ({"name": "x", "inner": {"rate": 1}}, r"f.toml: inner.rate: unknown key"),
    ({}, r"f.toml: name: required key is missing"),
    ({"name": 3}, r"f.toml: name: expected a string, got int 3"),
    ({"name": "x", "count": 1.5}, r"f.toml: count: expected an integer"),
    ({"name": "x", "count": True}, r"f.toml: count: expected an integer, got boolean"),
    ({"name": "x", "mode": "c"}, r"f.toml: mode: must be one of 'a', 'b'"),
    ({"name": "x", "inner": {"rate_hz": -1}}, r"f.toml: inner.rate_hz: must be > 0.0, got -1.0$"),
    ({"name": "x", "inner": 5}, r"f.toml: inner: expected a table"),
    ({"name": "x", "inner": {"beams": [0, "x"]}}, r"f.toml: inner.beams\[1\]: expected an integer"),
    # Bounds, each end, and the key of a tuple's item and a dict's value.
    ({"name": "x", "count": 0}, r"^f.toml: count: must be >= 1, got 0$"),
    ({"name": "x", "count": 9}, r"^f.toml: count: must be <= 8, got 9$"),
    ({"name": "x", "inner": {"beams": [0, 2]}}, r"^f.toml: inner.beams\[1\]: must be < 2, got 2$"),
    ({"name": "x", "inner": {"gains_db": {"a": 11}}}, r"^f.toml: inner.gains_db.a: must be <= 10.0, got 11.0$"),
    # NaN and infinities, bounded field or not, optional or not.
    ({"name": "x", "inner": {"rate_hz": math.nan}}, r"^f.toml: inner.rate_hz: must be a finite number, got nan$"),
    ({"name": "x", "inner": {"offset_s": -math.inf}}, r"^f.toml: inner.offset_s: must be a finite number, got -inf"),
    ({"name": "x", "maybe": math.inf}, r"^f.toml: maybe: must be a finite number, got inf$"),
    ({"name": "x", "inner": {"gains_db": {"a": math.nan}}}, r"^f.toml: inner.gains_db.a: must be a finite number"),
    # A check across fields raises FieldError: its field, under the table's prefix, is the key.
    ({"name": "x", "inner": {"offset_s": 0.1}}, r"^f.toml: inner.offset_s: must be below one period, got 0.1$"),
    ({"name": "x", "mode": "b", "inner": {"rate_hz": 200}}, r"^f.toml: inner.rate_hz: must be <= 100 in mode 'b'$"),
])
def test_errors_name_file_key_and_reason(data: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        from_dict(Outer, data, file="f.toml")


def test_a_prefix_goes_before_every_key() -> None:
    with pytest.raises(ConfigError, match=r"^f.toml: a.b.inner.rate_hz: must be > 0.0, got 0.0$"):
        from_dict(Outer, {"name": "x", "inner": {"rate_hz": 0}}, file="f.toml", prefix="a.b")


def test_objects_built_in_code_are_checked_the_same_way() -> None:
    for kwargs, key, reason in [
        ({"rate_hz": 0.0}, "rate_hz", "must be > 0.0, got 0.0"),
        ({"rate_hz": math.nan}, "rate_hz", "must be a finite number, got nan"),
        ({"offset_s": math.inf}, "offset_s", "must be a finite number, got inf"),
        ({"rate_hz": True}, "rate_hz", "expected a number, got boolean True"),
        ({"rate_hz": "20"}, "rate_hz", "expected a number, got str '20'"),
        ({"beams": (0, True)}, "beams[1]", "expected an integer, got boolean True"),
        ({"beams": (0, 1.0)}, "beams[1]", "expected an integer, got float 1.0"),
        ({"gains_db": {"a": -20}}, "gains_db.a", "must be >= -10.0, got -20"),
    ]:
        with pytest.raises(FieldError) as info:
            Inner(**kwargs)
        assert (info.value.field, info.value.reason) == (key, reason)
        assert str(info.value) == f"{key}: {reason}"
    with pytest.raises(FieldError, match=r"^count: must be <= 8, got 10$"):
        replace(Outer("x"), count=10)
    assert Inner(rate_hz=1e-300, beams=(1, 0, 1)).rate_hz == 1e-300


@dataclass(frozen=True)
class Base:
    width_m: float = bounded(1.0, ge=0.5, le=2.0)

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class Wider(Base):
    """A new default; the bounds stay Base's."""

    width_m: float = 1.5


@dataclass(frozen=True)
class PlainMetadata:
    """The plain-data form (a package that may not import rvd): a mapping as bounds, and its own
    ValueError with ``field`` and ``reason``; the loader reads both, and checks the bounds itself."""

    lanes: int = field(default=3, metadata={"bounds": {"ge": 1, "le": 8}})

    def __post_init__(self) -> None:
        if self.lanes == 7:
            raise _OwnError("lanes", "7 is unlucky")


class _OwnError(ValueError):
    def __init__(self, field: str, reason: str) -> None:
        self.field, self.reason = field, reason
        super().__init__(f"{field}: {reason}")


def test_bounds_are_inherited_and_may_be_plain_data() -> None:
    assert field_bounds(Wider) == {"width_m": Bounds(ge=0.5, le=2.0)}
    with pytest.raises(FieldError, match=r"^width_m: must be <= 2.0, got 3.0$"):
        Wider(width_m=3.0)
    assert field_bounds(PlainMetadata) == {"lanes": Bounds(ge=1, le=8)}
    with pytest.raises(ConfigError, match=r"^f.toml: t.lanes: must be <= 8, got 9$"):
        from_dict(PlainMetadata, {"lanes": 9}, file="f.toml", prefix="t")
    with pytest.raises(ConfigError, match=r"^f.toml: t.lanes: 7 is unlucky$"):
        from_dict(PlainMetadata, {"lanes": 7}, file="f.toml", prefix="t")


@dataclass(frozen=True)
class Legacy:
    """A cross-field check with FieldError, a range with check_range, and a plain ValueError."""

    speed_mps: float = 1.0

    def __post_init__(self) -> None:
        if self.speed_mps > 10:
            raise FieldError("speed_mps", f"too fast, got {self.speed_mps}")
        if self.speed_mps == 5:
            raise ValueError("speed_mps: a plain ValueError")
        check_range("speed_mps", self.speed_mps, 0.0)


def test_field_errors_and_check_range_name_the_key_and_plain_errors_name_the_table() -> None:
    with pytest.raises(ConfigError, match=r"^f.toml: legacy.speed_mps: too fast, got 11.0$"):
        from_dict(Legacy, {"speed_mps": 11}, file="f.toml", prefix="legacy")
    with pytest.raises(ConfigError, match=r"^f.toml: legacy.speed_mps: must be >= 0.0, got -1.0$"):
        from_dict(Legacy, {"speed_mps": -1}, file="f.toml", prefix="legacy")
    # No message is parsed: a plain ValueError is reported at its table, in its own words.
    with pytest.raises(ConfigError, match=r"^f.toml: legacy: speed_mps: a plain ValueError$"):
        from_dict(Legacy, {"speed_mps": 5}, file="f.toml", prefix="legacy")
    with pytest.raises(FieldError):
        Legacy(speed_mps=-1.0)


def test_bounds_refuse_nonsense_declarations() -> None:
    for kwargs in ({"ge": 0, "gt": 0}, {"le": 1, "lt": 1}, {}, {"ge": 2, "le": 1}, {"le": math.inf}):
        with pytest.raises(TypeError):
            Bounds(**kwargs)

    @dataclass(frozen=True)
    class NotANumber:
        label: str = bounded("x", ge=0)

    with pytest.raises(TypeError, match="not a number"):
        check_fields(NotANumber())


def test_bounds_messages_name_the_end_passed() -> None:
    b = Bounds(gt=0.0, lt=1.0)
    assert b.violation(0.5) is None
    assert b.violation(0.0) == "must be > 0.0, got 0.0"
    assert b.violation(1.0) == "must be < 1.0, got 1.0"
    assert Bounds(ge=0.1, le=36_000).violation(40_000.0) == "must be <= 36000, got 40000.0"


def test_field_errors_pickle() -> None:
    exc: Any = pickle.loads(pickle.dumps(FieldError("a.b", "why")))
    assert (exc.field, exc.reason, str(exc)) == ("a.b", "why", "a.b: why")


def test_toml_syntax_error_and_missing_file(tmp_path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    with pytest.raises(ConfigError, match=r"bad.toml: -: not valid TOML"):
        load(Outer, bad)
    with pytest.raises(ConfigError, match=r"missing.toml: -: file not found"):
        load(Outer, tmp_path / "missing.toml")


def test_toml_nan_and_inf_are_refused(tmp_path) -> None:
    path = tmp_path / "n.toml"
    path.write_text('name = "x"\n[inner]\nrate_hz = nan\n')
    with pytest.raises(ConfigError) as info:
        load(Outer, path)
    assert str(info.value) == f"{path}: inner.rate_hz: must be a finite number, got nan"
