"""Every bounded config field, found by walking the config classes: NaN, infinities and values just
past either end are refused with one line naming the file and the full dotted key; the default and
the ends themselves load.

Generic: a new field declared with bounds (``rvd.typed_config.bounded``, or sim's plain-data
metadata) in any table a scenario or a training config reaches is covered without touching this file.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import subprocess
import sys
import types
import typing
from collections.abc import Iterator
from pathlib import Path
from typing import Any, get_args, get_origin, get_type_hints

import pytest

from harness.scenario import Scenario, load_scenario, shipped_scenarios
from rvd import typed_config
from rvd.errors import ConfigError
from rvd.training.config import CONFIG_DIR, TrainConfig, load_train_config
from rvd.typed_config import Bounds, FieldError

FILE = "x.toml"


@dataclasses.dataclass(frozen=True)
class Case:
    """One numeric field of a table reached from a root config class.

    ``path`` is the table's dotted key (``""`` for the root), ``name`` the field; ``number`` is
    float or int; ``shape`` "one", "items" (a tuple: its first item is set) or "values" (a dict:
    its first value is set).
    """

    root: type
    path: str
    cls: type
    name: str
    number: type
    shape: str
    bounds: Bounds | None

    @property
    def field_key(self) -> str:
        return f"{self.path}.{self.name}" if self.path else self.name

    def id(self) -> str:
        return f"{self.root.__name__}:{self.field_key}"


def _tables(cls: type, path: str = "") -> Iterator[tuple[str, type]]:
    """Every config dataclass reached from ``cls`` (itself included), with its dotted key."""
    yield path, cls
    hints = get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        tp = hints[f.name]
        options = get_args(tp) if get_origin(tp) in (typing.Union, types.UnionType) else (tp,)
        for option in options:
            if dataclasses.is_dataclass(option):
                yield from _tables(option, f"{path}.{f.name}" if path else f.name)


def _numeric(tp: Any) -> tuple[type, str] | None:
    if get_origin(tp) in (typing.Union, types.UnionType):
        options = [t for t in get_args(tp) if t is not type(None)]
        if len(options) != 1:
            return None
        tp = options[0]
    if tp in (float, int):
        return tp, "one"
    args = [a for a in get_args(tp) if a is not Ellipsis]
    if get_origin(tp) is tuple and args and all(a is args[0] for a in args) and args[0] in (float, int):
        return args[0], "items"
    if get_origin(tp) is dict and args[-1] in (float, int):
        return args[-1], "values"
    return None


def _field_type(case: Case) -> Any:
    """The field's tuple type, unwrapped from ``| None``."""
    tp = get_type_hints(case.cls)[case.name]
    options = [t for t in get_args(tp) if t is not type(None)] if get_origin(tp) in (typing.Union,
                                                                                     types.UnionType) else [tp]
    return options[0]


def _cases(root: type) -> list[Case]:
    cases = []
    for path, cls in _tables(root):
        bounds = typed_config.field_bounds(cls)
        hints = get_type_hints(cls)
        for f in dataclasses.fields(cls):
            found = _numeric(hints[f.name]) if f.init else None
            if found is not None:
                cases.append(Case(root, path, cls, f.name, *found, bounds.get(f.name)))
    return cases


CASES = _cases(Scenario) + _cases(TrainConfig)
BOUNDED = [c for c in CASES if c.bounds is not None]
FLOATS = [c for c in CASES if c.number is float]


def _bases(root: type) -> list[dict[str, Any]]:
    """Complete, valid inputs for ``root``: the shipped scenarios or training configs as run."""
    if root is Scenario:
        return [load_scenario(p).to_dict() for p in shipped_scenarios()]
    return [typed_config.to_dict(load_train_config(p)) for p in sorted(CONFIG_DIR.glob("*.toml"))]


BASES = {root: _bases(root) for root in (Scenario, TrainConfig)}


def _table(data: dict[str, Any], path: str) -> dict[str, Any] | None:
    for part in path.split(".") if path else []:
        data = data.get(part)
        if not isinstance(data, dict):
            return None
    return data


def _with_value(case: Case, value: Any, *, every_item: bool = False) -> tuple[dict[str, Any], str]:
    """A valid input for ``case.root`` with ``value`` put into the field (its first item or value,
    or every item), and the key it is refused under."""
    bases = BASES[case.root]
    base = next((b for b in bases if _table(b, case.path) is not None), bases[0])
    data = copy.deepcopy(base)
    table = data
    for part in case.path.split(".") if case.path else []:
        table = table.setdefault(part, {})
    key = case.field_key
    if case.shape == "one":
        table[case.name] = value
    elif case.shape == "items":
        present = table.get(case.name)
        if present:
            items = [value] * len(present) if every_item else [value, *present[1:]]
        else:  # an optional pair the scenario leaves out (a [look] key): both ends at the value
            n = len([a for a in get_args(_field_type(case)) if a is not Ellipsis]) or 1
            items = [value] * n
        table[case.name] = items
        key += "[0]"
    else:
        values = dict(table.get(case.name) or {})
        first = next(iter(values), "x")
        values[first] = value
        table[case.name] = values
        key += f".{first}"
    return data, key


def _outside(case: Case) -> list[tuple[float, str]]:
    """Values just past each end of the case's bounds, with the end as the message writes it."""
    b = case.bounds
    assert b is not None
    step_down = (lambda v: v - 1) if case.number is int else (lambda v: math.nextafter(v, -math.inf))
    step_up = (lambda v: v + 1) if case.number is int else (lambda v: math.nextafter(v, math.inf))
    out = []
    if b.ge is not None:
        out.append((step_down(b.ge), f">= {b.ge!r}"))
    if b.gt is not None:
        out.append((b.gt, f"> {b.gt!r}"))
    if b.le is not None:
        out.append((step_up(b.le), f"<= {b.le!r}"))
    if b.lt is not None:
        out.append((b.lt, f"< {b.lt!r}"))
    return out


def _inside(case: Case) -> list[float]:
    """The ends themselves (just inside an open end)."""
    b = case.bounds
    assert b is not None
    step_down = (lambda v: v - 1) if case.number is int else (lambda v: math.nextafter(v, -math.inf))
    step_up = (lambda v: v + 1) if case.number is int else (lambda v: math.nextafter(v, math.inf))
    ends = [b.ge, step_up(b.gt) if b.gt is not None else None, b.le,
            step_down(b.lt) if b.lt is not None else None]
    return [case.number(e) for e in ends if e is not None]


def _refused(case: Case, value: Any) -> tuple[str, str]:
    data, key = _with_value(case, value)
    with pytest.raises(ConfigError) as info:
        typed_config.from_dict(case.root, data, file=FILE)
    message = str(info.value)
    assert "\n" not in message, message
    assert message.startswith(f"{FILE}: {key}: "), message
    return message, key


def test_the_walk_finds_the_tables() -> None:
    assert len(BOUNDED) >= 100
    keys = {c.field_key for c in BOUNDED}
    for key in ("traffic.tick_s", "traffic.sumo.lanes", "traffic.highway_env.vehicles_density", "ego.start_lane",
                "rig.scale", "cameras.sun_elevation_deg", "radar.long.half_fov_deg", "radar.actor_rcs_dbsm",
                "clocks.radar.rate_hz", "egomotion.drift_time_constant_s", "detector.p_max",
                "model.priors.scales", "optim.lr", "augment.crop_p", "iterations"):
        assert key in keys, key
    # The shipped training configs load into TrainConfig, the root walked here.
    assert {type(load_train_config(p)) for p in CONFIG_DIR.glob("*.toml")} == {TrainConfig}


@pytest.mark.parametrize("case", FLOATS, ids=Case.id)
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf], ids=["nan", "inf", "-inf"])
def test_float_fields_refuse_nan_and_infinities(case: Case, value: float) -> None:
    message, key = _refused(case, value)
    assert message == f"{FILE}: {key}: must be a finite number, got {value}"


@pytest.mark.parametrize("case", BOUNDED, ids=Case.id)
def test_bounded_fields_refuse_values_past_either_end(case: Case) -> None:
    if case.number is int:
        for value in (math.nan, math.inf, -math.inf):
            message, _ = _refused(case, value)
            assert f"expected an integer, got float {value}" in message
    for value, end in _outside(case):
        message, key = _refused(case, value)
        assert message == f"{FILE}: {key}: must be {end}, got {value}"


@pytest.mark.parametrize("case", BOUNDED, ids=Case.id)
def test_bounded_fields_load_at_their_default_and_their_ends(case: Case) -> None:
    default = next(f for f in dataclasses.fields(case.cls) if f.name == case.name).default
    values = _inside(case)
    if default is not dataclasses.MISSING and default is not None:
        values.append(default[0] if case.shape == "items" else default)
    own = [f"must be {end}, got" for _, end in _outside(case)] + ["must be a finite number"]
    for value in values:
        data, key = _with_value(case, float(value) if case.shape == "values" else value, every_item=True)
        try:
            typed_config.from_dict(case.root, data, file=FILE)
        except ConfigError as exc:
            # A check across fields may refuse an end with the shipped values of the other fields
            # (rate_hz = 1000 with a phase offset of 4.7 ms, rig.scale = 0.05 with a 224-row crop);
            # the field's own bounds must not.
            assert not any(str(exc).startswith(f"{FILE}: {key}: {reason}") for reason in own), str(exc)


def _instance(case: Case) -> Any:
    """The object of the case's table in a shipped config as loaded."""
    obj = typed_config.from_dict(case.root, BASES[case.root][0], file=FILE)
    for part in case.path.split(".") if case.path else []:
        obj = getattr(obj, part)
    return obj


#: Tables whose classes cannot check themselves when built in code: sim may not import rvd
#: (docs/architecture.md), so its bounds are metadata that only the loader reads.
LOADER_ONLY_MODULES = ("sim.",)
IN_CODE = [c for c in BOUNDED + [c for c in FLOATS if c.bounds is None and typed_config.field_bounds(c.cls)]
           if not c.cls.__module__.startswith(LOADER_ONLY_MODULES)]


@pytest.mark.parametrize("case", IN_CODE, ids=Case.id)
def test_objects_built_in_code_are_checked_the_same_way(case: Case) -> None:
    obj = _instance(case)
    if obj is None:  # an optional table no shipped config sets ([look]): its defaults
        obj = case.cls()
    bad = [math.nan, math.inf] if case.number is float else [True]
    bad += [v for v, _ in _outside(case)] if case.bounds is not None else []
    for value in bad:
        current = getattr(obj, case.name)
        if case.shape == "items":
            rest = current[1:] if current is not None else (value,) * (len(get_args(_field_type(case))) - 1)
            new, field = (value, *rest), f"{case.name}[0]"
        elif case.shape == "values":
            first = next(iter(current))
            new, field = {**current, first: value}, f"{case.name}.{first}"
        else:
            new, field = value, case.name
        with pytest.raises(FieldError) as info:
            dataclasses.replace(obj, **{case.name: new})
        assert info.value.field == field, str(info.value)


BASE = """
name = "t"
description = "test"
seed = 1
duration_s = 5.0
[traffic]
backend = "highway-env"
"""


@pytest.mark.parametrize("literal", ["nan", "inf", "-inf", "+nan"])
def test_a_toml_nan_or_infinity_is_one_line_naming_file_and_key(tmp_path: Path, literal: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(BASE + f"tick_s = {literal}\n")
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    value = float(literal)
    assert str(info.value) == f"{path}: traffic.tick_s: must be a finite number, got {value}"


def test_scenarios_check_refuses_nan_without_a_traceback(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(BASE + "tick_s = nan\n")
    proc = subprocess.run([sys.executable, "-m", "rvd.cli", "scenarios", "--check", str(path)],
                          capture_output=True, text=True, check=False)
    assert proc.returncode == 2
    assert proc.stderr == f"rvd scenarios: error: {path}: traffic.tick_s: must be a finite number, got nan\n"


def test_an_unknown_training_config_name_lists_the_shipped_ones():
    import pytest

    from rvd.errors import ConfigError
    from rvd.training.config import load_train_config

    with pytest.raises(ConfigError) as e:
        load_train_config("cpuu")
    assert str(e.value) == "cpuu: -: no such file, nor a shipped config (shipped: cpu, paper)"
    assert "rvd/configs" not in str(e.value)  # not a path inside the installed package
