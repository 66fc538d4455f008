"""The strict TOML loader: every kind of error names the file and the key."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import pytest

from rvd.errors import ConfigError
from rvd.typed_config import from_dict, load, to_dict


@dataclass(frozen=True)
class Inner:
    rate_hz: float = 20.0
    beams: tuple[int, ...] = (0, 1)

    def __post_init__(self) -> None:
        if self.rate_hz <= 0:
            raise ValueError(f"rate_hz: must be > 0, got {self.rate_hz}")


@dataclass(frozen=True)
class Outer:
    name: str
    mode: Literal["a", "b"] = "a"
    count: int = 1
    enabled: bool = True
    maybe: float | None = None
    inner: Inner = field(default_factory=Inner)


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
    ({"name": "x", "inner": {"rate_hz": -1}}, r"f.toml: inner.rate_hz: must be > 0"),
    ({"name": "x", "inner": 5}, r"f.toml: inner: expected a table"),
    ({"name": "x", "inner": {"beams": [0, "x"]}}, r"f.toml: inner.beams\[1\]: expected an integer"),
])
def test_errors_name_file_key_and_reason(data: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        from_dict(Outer, data, file="f.toml")


def test_toml_syntax_error_and_missing_file(tmp_path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    with pytest.raises(ConfigError, match=r"bad.toml: -: not valid TOML"):
        load(Outer, bad)
    with pytest.raises(ConfigError, match=r"missing.toml: -: file not found"):
        load(Outer, tmp_path / "missing.toml")
