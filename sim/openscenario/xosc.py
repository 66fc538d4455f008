"""Parse and validate an OpenSCENARIO 1.x file (.xosc) into :class:`sim.openscenario.model.OpenScenario`.

rvd reads a documented subset (docs/openscenario.md): every element and attribute of the file is
either read, or read and documented as unused (a Vehicle's Performance, Axles and Properties, a
SceneGraphFile), or refused with one line naming the file and the element::

    cut-in.xosc: Storyboard/Story[s]/Act[a]/ManeuverGroup[g]/Maneuver[m]/Event[e]/Action[go]/PrivateAction/
    RoutingAction: not in rvd's OpenSCENARIO subset (docs/openscenario.md)

(one line; broken here to fit).

Nothing outside the subset is ever skipped silently. Parameters: ``ParameterDeclarations`` at the top
of the file (and in a catalog entry, overridden by its reference's ``ParameterAssignments``), ``$name``
references in any attribute, and ``${...}`` expressions of numbers, parameters, ``+ - * /`` and
brackets. ``overrides`` replace declared values (an unknown name is refused: :class:`OpenScenarioError`
with ``parameter`` set). Pure Python over ``xml.etree``: it runs wherever the scenario loads.
"""

from __future__ import annotations

import ast
import hashlib
import math
import operator
import re
import xml.etree.ElementTree as ET
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import sim.openscenario.model as m
from sim.openscenario.opendrive import DRIVABLE_LANE_TYPES, OpenDriveError, Road, read_roads

SUBSET = "not in rvd's OpenSCENARIO subset (docs/openscenario.md)"

#: OpenSCENARIO vehicleCategory -> rvd actor class (tram and train are refused: no rails here).
VEHICLE_CLASSES = {"car": "car", "van": "van", "truck": "truck", "semitrailer": "truck", "trailer": "truck",
                   "bus": "bus", "motorbike": "motorcycle", "bicycle": "bicycle"}
#: Entity names that make an entity the rig's ego (compared case-insensitively).
EGO_NAMES = ("ego", "hero")
_ENTITY_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.\-]*$")
_RULES = ("greaterThan", "lessThan", "equalTo", "greaterOrEqual", "lessOrEqual", "notEqualTo")
_SHAPES = ("step", "linear", "cubic", "sinusoidal")
_PARAM_TYPES = ("double", "integer", "unsignedInt", "unsignedShort", "string", "boolean")
_DISTANCE_TYPES = {"longitudinal": "longitudinal", "lateral": "lateral", "cartesianDistance": "euclidean",
                   "euclidianDistance": "euclidean", "euclideanDistance": "euclidean"}


class OpenScenarioError(ValueError):
    """A file outside the subset or not valid: ``str`` is ``"FILE: ELEMENT: REASON"``, one line.

    ``parameter`` names the parameter of an override that is refused (unknown name, wrong type), so
    the scenario loader can name its own key."""

    def __init__(self, file: str, element: str, reason: str, parameter: str | None = None) -> None:
        self.file, self.element, self.reason, self.parameter = file, element, reason, parameter
        super().__init__(" ".join(f"{file}: {element}: {reason}".split()))

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (self.file, self.element, self.reason, self.parameter))


def sha256_file(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


# ----------------------------------------------------------------------------- expressions

_BINARY: dict[type, Callable[[float, float], float]] = {ast.Add: operator.add, ast.Sub: operator.sub,
                                                        ast.Mult: operator.mul, ast.Div: operator.truediv}


def _evaluate(node: ast.AST, names: Mapping[str, Any]) -> float:
    if isinstance(node, ast.Expression):
        return _evaluate(node.body, names)
    if isinstance(node, ast.Constant) and isinstance(node.value, int | float) and not isinstance(node.value, bool):
        return float(node.value)
    if isinstance(node, ast.Name):
        value = names[node.id]
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"parameter ${node.id} is not a number")
        return float(value)
    if isinstance(node, ast.BinOp) and type(node.op) in _BINARY:
        return _BINARY[type(node.op)](_evaluate(node.left, names), _evaluate(node.right, names))
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub | ast.UAdd):
        value = _evaluate(node.operand, names)
        return -value if isinstance(node.op, ast.USub) else value
    raise ValueError("only numbers, $parameters, + - * / and brackets")


# ----------------------------------------------------------------------------- the parser

class _Reader:
    """Reads one file's elements strictly; ``params`` is the parameter scope of this file (or entry)."""

    def __init__(self, file: str, params: dict[str, Any]) -> None:
        self.file = file
        self.params = params

    def fail(self, path: str, reason: str, parameter: str | None = None) -> OpenScenarioError:
        return OpenScenarioError(self.file, path, reason, parameter)

    # --- structure

    def children(self, el: ET.Element, path: str, allowed: tuple[str, ...]) -> list[ET.Element]:
        """The element's children, refusing any whose tag is not in ``allowed``."""
        kids = list(el)
        for kid in kids:
            if kid.tag not in allowed:
                raise self.fail(f"{path}/{kid.tag}", SUBSET)
        return kids

    def one(self, el: ET.Element, path: str, tag: str, *, optional: bool = False) -> ET.Element | None:
        found = el.findall(tag)
        if len(found) > 1:
            raise self.fail(f"{path}/{tag}", "given more than once")
        if not found:
            if optional:
                return None
            raise self.fail(f"{path}/{tag}", "required element is missing")
        return found[0]

    def choice(self, el: ET.Element, path: str, allowed: tuple[str, ...]) -> ET.Element:
        """The element's one child, which must be one of ``allowed``."""
        kids = self.children(el, path, allowed)
        if len(kids) != 1:
            raise self.fail(path, f"expected exactly one of {', '.join(allowed)}, got {len(kids)} elements")
        return kids[0]

    def attrs(self, el: ET.Element, path: str, known: tuple[str, ...]) -> None:
        for name in el.attrib:
            if name not in known:
                raise self.fail(f"{path}@{name}", SUBSET)

    # --- values

    def entity_refs(self, el: ET.Element, path: str, names: set[str]) -> list[str]:
        """The ``entityRef`` of every ``EntityRef`` child of ``el``, each the name of a declared entity."""
        refs = []
        for ref in self.children(el, path, ("EntityRef",)):
            self.attrs(ref, f"{path}/EntityRef", ("entityRef",))
            name = self.raw(ref, f"{path}/EntityRef", "entityRef")
            if name not in names:
                raise self.fail(f"{path}/EntityRef@entityRef", f"no entity named {name!r}")
            refs.append(name)
        return refs

    def raw(self, el: ET.Element, path: str, name: str, default: str | None = None) -> str:
        text = el.get(name)
        if text is None:
            if default is None:
                raise self.fail(f"{path}@{name}", "required attribute is missing")
            return default
        return self.resolve(text, f"{path}@{name}")

    def resolve(self, text: str, where: str) -> str:
        """An attribute's text with a ``$name`` reference or a ``${...}`` expression replaced."""
        text = text.strip()
        if not text.startswith("$"):
            return text
        if text.startswith("${") and text.endswith("}"):
            expr = re.sub(r"\$([A-Za-z_][A-Za-z0-9_]*)", r"\1", text[2:-1])
            try:
                value = _evaluate(ast.parse(expr, mode="eval"), _Names(self.params))
            except KeyError as exc:
                raise self.fail(where, f"unknown parameter ${exc.args[0]}") from None
            except (SyntaxError, ValueError, ZeroDivisionError) as exc:
                raise self.fail(where, f"expression {text!r}: {exc}") from None
            return repr(value)
        name = text[1:]
        if name not in self.params:
            raise self.fail(where, f"unknown parameter ${name} (declared: {', '.join(self.params) or 'none'})")
        return _text(self.params[name])

    def number(self, el: ET.Element, path: str, name: str, default: float | None = None, *,
               ge: float | None = None, gt: float | None = None) -> float:
        text = self.raw(el, path, name, None if default is None else repr(default))
        try:
            value = float(text)
        except ValueError:
            raise self.fail(f"{path}@{name}", f"expected a number, got {text!r}") from None
        if not math.isfinite(value):
            raise self.fail(f"{path}@{name}", f"must be a finite number, got {text}")
        if ge is not None and value < ge:
            raise self.fail(f"{path}@{name}", f"must be >= {ge}, got {value}")
        if gt is not None and value <= gt:
            raise self.fail(f"{path}@{name}", f"must be > {gt}, got {value}")
        return value

    def integer(self, el: ET.Element, path: str, name: str) -> int:
        value = self.number(el, path, name)
        if value != int(value):
            raise self.fail(f"{path}@{name}", f"expected an integer, got {value}")
        return int(value)

    def boolean(self, el: ET.Element, path: str, name: str, default: bool | None = None) -> bool:
        text = self.raw(el, path, name, None if default is None else ("true" if default else "false"))
        if text not in ("true", "false"):
            raise self.fail(f"{path}@{name}", f"expected true or false, got {text!r}")
        return text == "true"

    def enum(self, el: ET.Element, path: str, name: str, allowed: tuple[str, ...], default: str | None = None,
             *, known: tuple[str, ...] = ()) -> str:
        """One of ``allowed``; a valid OpenSCENARIO value rvd does not take (in ``known``) is refused as
        outside the subset, anything else as not a value of the attribute."""
        text = self.raw(el, path, name, default)
        if text in allowed:
            return text
        if text in known:
            raise self.fail(f"{path}@{name}={text}", SUBSET)
        raise self.fail(f"{path}@{name}", f"must be one of {', '.join(allowed)}, got {text!r}")


class _Names(Mapping[str, Any]):
    """The parameter scope as names for the expression evaluator (KeyError for an unknown one)."""

    def __init__(self, params: Mapping[str, Any]) -> None:
        self._p = params

    def __getitem__(self, key: str) -> Any:
        return self._p[key]

    def __iter__(self):  # pragma: no cover - Mapping protocol
        return iter(self._p)

    def __len__(self) -> int:  # pragma: no cover - Mapping protocol
        return len(self._p)


def _text(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _read_xml(path: Path, file: str) -> ET.Element:
    try:
        return ET.parse(path).getroot()
    except FileNotFoundError:
        raise OpenScenarioError(file, "-", "file not found") from None
    except IsADirectoryError:
        raise OpenScenarioError(file, "-", "is a directory, not an .xosc file") from None
    except ET.ParseError as exc:
        raise OpenScenarioError(file, "-", f"not well-formed XML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise OpenScenarioError(file, "-", f"cannot be read: {exc}") from None


def _declare(reader: _Reader, el: ET.Element, path: str, scope: dict[str, Any], types: dict[str, str]) -> None:
    """Read ``ParameterDeclarations`` into ``scope`` (name -> typed value) and ``types``."""
    for decl in reader.children(el, path, ("ParameterDeclaration",)):
        name = decl.get("name", "")
        where = f"{path}/ParameterDeclaration[{name}]"
        reader.attrs(decl, where, ("name", "parameterType", "value"))
        reader.children(decl, where, ())
        if not re.match(r"^[A-Za-z_][A-Za-z0-9_]*$", name):
            raise reader.fail(where, f"a parameter name is letters, digits and _, got {name!r}")
        if name in types:
            raise reader.fail(where, "declared twice")
        ptype = reader.enum(decl, where, "parameterType", _PARAM_TYPES, known=("dateTime",))
        text = reader.raw(decl, where, "value")
        scope[name] = _typed(reader, where, ptype, text)
        types[name] = ptype


def _typed(reader: _Reader, where: str, ptype: str, text: str) -> Any:
    try:
        if ptype == "double":
            value = float(text)
            if not math.isfinite(value):
                raise ValueError
            return value
        if ptype in ("integer", "unsignedInt", "unsignedShort"):
            value = int(text)
            if ptype != "integer" and value < 0:
                raise ValueError
            return value
        if ptype == "boolean":
            if text not in ("true", "false"):
                raise ValueError
            return text == "true"
        return text
    except ValueError:
        raise reader.fail(where, f"{text!r} is not a value of type {ptype}") from None


def _override(reader: _Reader, name: str, value: Any, ptype: str) -> Any:
    """An override's value as the declared type (TOML numbers for double and integer parameters,
    strings for string ones, booleans for boolean ones)."""
    where = f"ParameterDeclarations/ParameterDeclaration[{name}]"
    ok: Any
    if ptype == "double":
        ok = not isinstance(value, bool) and isinstance(value, int | float) and math.isfinite(value)
        result: Any = float(value) if ok else None
    elif ptype in ("integer", "unsignedInt", "unsignedShort"):
        ok = not isinstance(value, bool) and isinstance(value, int | float) and float(value).is_integer() \
            and (ptype == "integer" or value >= 0)
        result = int(value) if ok else None
    elif ptype == "boolean":
        ok, result = isinstance(value, bool), value
    else:
        ok, result = isinstance(value, str), value
    if not ok:
        raise reader.fail(where, f"the override {value!r} is not a value of type {ptype}", parameter=name)
    return result


class _Parser:
    """One .xosc and the catalogs it references."""

    def __init__(self, path: Path, display: str, overrides: Mapping[str, Any]) -> None:
        self.path = path
        self.display = display
        self.overrides = dict(overrides)
        self.sources: list[m.Source] = []
        self.catalog_dirs: dict[str, Path] = {}
        self._catalog_cache: dict[Path, ET.Element] = {}

    # --- top level

    def parse(self) -> m.OpenScenario:
        root = _read_xml(self.path, self.display)
        self.sources.append(m.Source("openscenario", str(self.path), sha256_file(self.path)))
        params: dict[str, Any] = {}
        types: dict[str, str] = {}
        r = _Reader(self.display, params)
        if root.tag != "OpenSCENARIO":
            raise r.fail(root.tag, "the root element must be OpenSCENARIO")
        r.attrs(root, "OpenSCENARIO", ())
        top = ("FileHeader", "ParameterDeclarations", "CatalogLocations", "RoadNetwork", "Entities", "Storyboard")
        r.children(root, "OpenSCENARIO", top)
        header = r.one(root, "OpenSCENARIO", "FileHeader")
        assert header is not None
        r.attrs(header, "FileHeader", ("revMajor", "revMinor", "date", "description", "author"))
        r.children(header, "FileHeader", ())
        if r.raw(header, "FileHeader", "revMajor") != "1":
            raise r.fail("FileHeader@revMajor", f"rvd reads OpenSCENARIO 1.x, got {header.get('revMajor')!r}")
        decls = r.one(root, "OpenSCENARIO", "ParameterDeclarations", optional=True)
        if decls is not None:
            _declare(r, decls, "ParameterDeclarations", params, types)
        for name in sorted(self.overrides):
            if name not in types:
                raise r.fail("ParameterDeclarations", f"no parameter {name!r} to override (declared: "
                             f"{', '.join(types) or 'none'})", parameter=name)
            params[name] = _override(r, name, self.overrides[name], types[name])
        locations = r.one(root, "OpenSCENARIO", "CatalogLocations", optional=True)
        if locations is not None:
            self._catalog_locations(r, locations)
        network = r.one(root, "OpenSCENARIO", "RoadNetwork")
        assert network is not None
        road_file = self._road_network(r, network)
        entities_el = r.one(root, "OpenSCENARIO", "Entities")
        assert entities_el is not None
        entities = self._entities(r, entities_el)
        names = {e.name for e in entities}
        board = r.one(root, "OpenSCENARIO", "Storyboard")
        assert board is not None
        r.attrs(board, "Storyboard", ())
        r.children(board, "Storyboard", ("Init", "Story", "StopTrigger"))
        init_el = r.one(board, "Storyboard", "Init")
        assert init_el is not None
        init = self._init(r, init_el, names)
        ego = next((e.name for e in entities if e.is_ego), None)
        # no Story: the entities keep their Init speeds and lanes (a vehicle stopped in lane)
        stories = tuple(self._story(r, el, names, ego) for el in board.findall("Story"))
        stop_el = r.one(board, "Storyboard", "StopTrigger", optional=True)
        stop = self._trigger(r, stop_el, "Storyboard/StopTrigger", names) if stop_el is not None else m.Trigger()
        scenario = m.OpenScenario(file=self.display, parameters=dict(params), entities=entities, init=init,
                                  stories=stories, stop=stop, road_network=road_file, sources=tuple(self.sources))
        _check_positions(r, scenario)
        return scenario

    def _catalog_locations(self, r: _Reader, el: ET.Element) -> None:
        for kid in r.children(el, "CatalogLocations", ("VehicleCatalog", "PedestrianCatalog")):
            where = f"CatalogLocations/{kid.tag}"
            r.attrs(kid, where, ())
            r.children(kid, where, ("Directory",))
            d = r.one(kid, where, "Directory")
            assert d is not None
            r.attrs(d, f"{where}/Directory", ("path",))
            folder = (self.path.parent / r.raw(d, f"{where}/Directory", "path")).resolve()
            if not folder.is_dir():
                raise r.fail(f"{where}/Directory@path", f"no such folder: {d.get('path')}")
            self.catalog_dirs[kid.tag] = folder

    def _road_network(self, r: _Reader, el: ET.Element) -> str | None:
        r.attrs(el, "RoadNetwork", ())
        r.children(el, "RoadNetwork", ("LogicFile", "SceneGraphFile"))
        logic = r.one(el, "RoadNetwork", "LogicFile", optional=True)
        scene = r.one(el, "RoadNetwork", "SceneGraphFile", optional=True)
        if scene is not None:  # read and not used: rvd draws the road from the network (documented)
            r.attrs(scene, "RoadNetwork/SceneGraphFile", ("filepath",))
        if logic is None:
            return None
        r.attrs(logic, "RoadNetwork/LogicFile", ("filepath",))
        path = (self.path.parent / r.raw(logic, "RoadNetwork/LogicFile", "filepath")).resolve()
        if not path.is_file():
            raise r.fail("RoadNetwork/LogicFile@filepath", f"file not found: {logic.get('filepath')}")
        return str(path)

    # --- entities

    def _entities(self, r: _Reader, el: ET.Element) -> tuple[m.Entity, ...]:
        r.attrs(el, "Entities", ())
        out: list[m.Entity] = []
        for obj in r.children(el, "Entities", ("ScenarioObject",)):
            name = obj.get("name", "")
            where = f"Entities/ScenarioObject[{name}]"
            r.attrs(obj, where, ("name",))
            if not _ENTITY_NAME.match(name):
                raise r.fail(where, f"an entity name is letters, digits, '_', '.' and '-', got {name!r}")
            if any(e.name == name for e in out):
                raise r.fail(where, "two entities have this name")
            body = r.choice(obj, where, ("Vehicle", "Pedestrian", "CatalogReference"))
            is_ego = name.lower() in EGO_NAMES
            if body.tag == "CatalogReference":
                out.append(self._catalog_entity(r, body, f"{where}/CatalogReference", name, is_ego))
            else:
                out.append(_object(r, body, f"{where}/{body.tag}", name, is_ego))
        if not out:
            raise r.fail("Entities", "no ScenarioObject")
        egos = [e.name for e in out if e.is_ego]
        if len(egos) > 1:
            raise r.fail("Entities", f"more than one entity is named as the ego: {', '.join(egos)}")
        return tuple(out)

    def _catalog_entity(self, r: _Reader, ref: ET.Element, where: str, name: str, is_ego: bool) -> m.Entity:
        r.attrs(ref, where, ("catalogName", "entryName"))
        r.children(ref, where, ("ParameterAssignments",))
        catalog, entry = r.raw(ref, where, "catalogName"), r.raw(ref, where, "entryName")
        for tag, folder in sorted(self.catalog_dirs.items()):
            for file in sorted(folder.glob("*.xosc")):
                root = self._catalog_root(file)
                cat = root.find("Catalog")
                if cat is None or cat.get("name") != catalog:
                    continue
                for item in cat:
                    if item.get("name") == entry and item.tag in ("Vehicle", "Pedestrian"):
                        if tag != f"{item.tag}Catalog":
                            raise r.fail(where, f"{catalog}/{entry} is a {item.tag}, found under {tag}")
                        if all(src.path != str(file) for src in self.sources):
                            self.sources.append(m.Source("openscenario_catalog", str(file), sha256_file(file)))
                        scope: dict[str, Any] = {}
                        types: dict[str, str] = {}
                        cr = _Reader(f"{file.name}", scope)
                        item_where = f"Catalog[{catalog}]/{item.tag}[{entry}]"
                        decls = item.find("ParameterDeclarations")
                        if decls is not None:
                            _declare(cr, decls, f"{item_where}/ParameterDeclarations", scope, types)
                        assigns = ref.find("ParameterAssignments")
                        for a in (list(assigns) if assigns is not None else []):
                            aw = f"{where}/ParameterAssignments/{a.tag}"
                            if a.tag != "ParameterAssignment":
                                raise r.fail(aw, SUBSET)
                            r.attrs(a, aw, ("parameterRef", "value"))
                            pname = r.raw(a, aw, "parameterRef")
                            if pname not in types:
                                raise r.fail(aw, f"{catalog}/{entry} declares no parameter {pname!r}")
                            scope[pname] = _typed(r, aw, types[pname], r.raw(a, aw, "value"))
                        return _object(cr, item, item_where, name, is_ego)
        raise r.fail(where, f"no entry {entry!r} in a catalog named {catalog!r} under CatalogLocations")

    def _catalog_root(self, file: Path) -> ET.Element:
        if file not in self._catalog_cache:
            self._catalog_cache[file] = _read_xml(file, file.name)
        return self._catalog_cache[file]

    # --- init

    def _init(self, r: _Reader, el: ET.Element, names: set[str]) -> tuple[m.Init, ...]:
        r.attrs(el, "Storyboard/Init", ())
        r.children(el, "Storyboard/Init", ("Actions",))
        actions = r.one(el, "Storyboard/Init", "Actions")
        assert actions is not None
        base = "Storyboard/Init/Actions"
        r.attrs(actions, base, ())
        out: dict[str, m.Init] = {}
        for priv in r.children(actions, base, ("Private",)):
            ent = priv.get("entityRef", "")
            where = f"{base}/Private[{ent}]"
            r.attrs(priv, where, ("entityRef",))
            if ent not in names:
                raise r.fail(f"{where}@entityRef", f"no entity named {ent!r}")
            if ent in out:
                raise r.fail(where, f"a second Private for {ent!r}: give each entity one")
            position: m.Position | None = None
            speed: float | None = None
            for pa in r.children(priv, where, ("PrivateAction",)):
                pw = f"{where}/PrivateAction"
                action = r.choice(pa, pw, ("TeleportAction", "LongitudinalAction", "LateralAction", "RoutingAction",
                                           "ControllerAction", "VisibilityAction", "SynchronizeAction",
                                           "AppearanceAction", "TrailerAction", "ActivateControllerAction"))
                aw = f"{pw}/{action.tag}"
                if action.tag == "TeleportAction":
                    if position is not None:
                        raise r.fail(aw, "a second TeleportAction for the entity")
                    r.attrs(action, aw, ())
                    pos_el = r.choice(action, aw, ("Position",))
                    position = _position(r, pos_el, f"{aw}/Position")
                elif action.tag == "LongitudinalAction":
                    if speed is not None:
                        raise r.fail(aw, "a second speed for the entity")
                    speed = _init_speed(r, action, aw)
                else:
                    raise r.fail(aw, f"{SUBSET}; Init takes a TeleportAction and an absolute, step-shaped SpeedAction")
            if position is None:
                raise r.fail(where, "no TeleportAction: every entity starts at a Position given in Init")
            out[ent] = m.Init(ent, position, speed, where)
        missing = sorted(names - set(out))
        if missing:
            raise r.fail(base, f"entity {missing[0]!r} has no Private: every entity starts at a Position given in Init")
        return tuple(out[n] for n in sorted(out))

    # --- the story

    def _story(self, r: _Reader, el: ET.Element, names: set[str], ego: str | None) -> m.Story:
        name = el.get("name", "")
        where = f"Storyboard/Story[{name}]"
        r.attrs(el, where, ("name",))
        acts = tuple(self._act(r, a, f"{where}/Act[{a.get('name', '')}]", names, ego)
                     for a in r.children(el, where, ("Act",)))
        if not acts:
            raise r.fail(f"{where}/Act", "required element is missing (at least one Act)")
        return m.Story(name, acts)

    def _act(self, r: _Reader, el: ET.Element, where: str, names: set[str], ego: str | None) -> m.Act:
        r.attrs(el, where, ("name",))
        r.children(el, where, ("ManeuverGroup", "StartTrigger", "StopTrigger"))
        groups = tuple(self._group(r, g, f"{where}/ManeuverGroup[{g.get('name', '')}]", names, ego)
                       for g in el.findall("ManeuverGroup"))
        if not groups:
            raise r.fail(f"{where}/ManeuverGroup", "required element is missing (at least one ManeuverGroup)")
        start_el = r.one(el, where, "StartTrigger", optional=True)
        stop_el = r.one(el, where, "StopTrigger", optional=True)
        start = self._trigger(r, start_el, f"{where}/StartTrigger", names) if start_el is not None else m.Trigger()
        stop = self._trigger(r, stop_el, f"{where}/StopTrigger", names) if stop_el is not None else m.Trigger()
        return m.Act(el.get("name", ""), groups, start, stop, where)

    def _group(self, r: _Reader, el: ET.Element, where: str, names: set[str], ego: str | None) -> m.ManeuverGroup:
        r.attrs(el, where, ("name", "maximumExecutionCount"))
        count = r.integer(el, where, "maximumExecutionCount")
        if count != 1:
            raise r.fail(f"{where}@maximumExecutionCount={count}", f"{SUBSET}: each maneuver group runs once")
        r.children(el, where, ("Actors", "Maneuver", "CatalogReference"))
        actors_el = r.one(el, where, "Actors")
        assert actors_el is not None
        aw = f"{where}/Actors"
        r.attrs(actors_el, aw, ("selectTriggeringEntities",))
        if r.boolean(actors_el, aw, "selectTriggeringEntities", False):
            raise r.fail(f"{aw}@selectTriggeringEntities=true", f"{SUBSET}: the actors are named")
        actors = r.entity_refs(actors_el, aw, names)
        if ego in actors:
            raise r.fail(f"{aw}/EntityRef[{ego}]", "the ego is driven by SUMO's driver model: rvd's subset "
                         "scripts every entity but the ego (docs/openscenario.md)")
        if not actors:
            raise r.fail(aw, "no EntityRef: the maneuvers would act on nobody")
        maneuvers = []
        for man in el.findall("Maneuver"):
            mw = f"{where}/Maneuver[{man.get('name', '')}]"
            r.attrs(man, mw, ("name",))
            r.children(man, mw, ("Event",))
            events = tuple(self._event(r, ev, f"{mw}/Event[{ev.get('name', '')}]", names)
                           for ev in man.findall("Event"))
            if not events:
                raise r.fail(f"{mw}/Event", "required element is missing (at least one Event)")
            maneuvers.append(m.Maneuver(man.get("name", ""), events))
        if el.find("CatalogReference") is not None:
            raise r.fail(f"{where}/CatalogReference", SUBSET)
        if not maneuvers:
            raise r.fail(f"{where}/Maneuver", "required element is missing (at least one Maneuver)")
        return m.ManeuverGroup(el.get("name", ""), tuple(actors), tuple(maneuvers))

    def _event(self, r: _Reader, el: ET.Element, where: str, names: set[str]) -> m.Event:
        r.attrs(el, where, ("name", "priority", "maximumExecutionCount"))
        priority = r.enum(el, where, "priority", ("overwrite", "override", "parallel", "skip"))
        count = r.integer(el, where, "maximumExecutionCount") if el.get("maximumExecutionCount") is not None else 1
        if count != 1:
            raise r.fail(f"{where}@maximumExecutionCount={count}", f"{SUBSET}: each event runs once")
        r.children(el, where, ("Action", "StartTrigger"))
        actions = []
        for act in el.findall("Action"):
            aw = f"{where}/Action[{act.get('name', '')}]"
            r.attrs(act, aw, ("name",))
            body = r.choice(act, aw, ("PrivateAction", "GlobalAction", "UserDefinedAction"))
            if body.tag != "PrivateAction":
                raise r.fail(f"{aw}/{body.tag}", SUBSET)
            actions.append(_story_action(r, body, f"{aw}/PrivateAction", names))
        if not actions:
            raise r.fail(f"{where}/Action", "required element is missing (at least one Action)")
        start_el = r.one(el, where, "StartTrigger", optional=True)
        start = self._trigger(r, start_el, f"{where}/StartTrigger", names) if start_el is not None else m.Trigger()
        return m.Event(el.get("name", ""), priority, tuple(actions), start, where)

    # --- triggers

    def _trigger(self, r: _Reader, el: ET.Element, where: str, names: set[str]) -> m.Trigger:
        r.attrs(el, where, ())
        groups = []
        for i, grp in enumerate(r.children(el, where, ("ConditionGroup",))):
            gw = f"{where}/ConditionGroup[{i}]"
            r.attrs(grp, gw, ())
            conds = tuple(_condition(r, c, f"{gw}/Condition[{c.get('name', '')}]", names)
                          for c in r.children(grp, gw, ("Condition",)))
            if not conds:
                raise r.fail(gw, "no Condition")
            groups.append(conds)
        return m.Trigger(tuple(groups))


def _object(r: _Reader, el: ET.Element, where: str, name: str, is_ego: bool) -> m.Entity:
    """A Vehicle or a Pedestrian (inline or a catalog's entry)."""
    if el.tag == "Vehicle":
        r.attrs(el, where, ("name", "vehicleCategory", "mass", "role", "model3d"))
        r.children(el, where, ("ParameterDeclarations", "BoundingBox", "Performance", "Axles", "Properties"))
        category = r.enum(el, where, "vehicleCategory", tuple(VEHICLE_CLASSES), known=("tram", "train"))
        actor_class = VEHICLE_CLASSES[category]
    else:
        r.attrs(el, where, ("name", "pedestrianCategory", "mass", "model", "model3d", "role"))
        r.children(el, where, ("ParameterDeclarations", "BoundingBox", "Properties"))
        r.enum(el, where, "pedestrianCategory", ("pedestrian",), known=("wheelchair", "animal"))
        actor_class = "pedestrian"
    # Performance, Axles and Properties are read and not used (docs/openscenario.md): rvd's scripted
    # entities follow the script exactly, and SUMO's own vehicles have their own types.
    box = r.one(el, where, "BoundingBox")
    assert box is not None
    bw = f"{where}/BoundingBox"
    r.attrs(box, bw, ())
    r.children(box, bw, ("Center", "Dimensions"))
    centre = r.one(box, bw, "Center")
    dims = r.one(box, bw, "Dimensions")
    assert centre is not None and dims is not None
    r.attrs(centre, f"{bw}/Center", ("x", "y", "z"))
    r.attrs(dims, f"{bw}/Dimensions", ("width", "length", "height"))
    size = tuple(r.number(dims, f"{bw}/Dimensions", k, gt=0.0) for k in ("length", "width", "height"))
    if size[0] > 30.0 or size[1] > 4.0 or size[2] > 5.0:
        raise r.fail(f"{bw}/Dimensions", f"{size[0]} x {size[1]} x {size[2]} m: rvd takes road users up to "
                     "30 m long, 4 m wide and 5 m high")
    cxy = (r.number(centre, f"{bw}/Center", "x"), r.number(centre, f"{bw}/Center", "y"))
    return m.Entity(name, actor_class, (size[0], size[1], size[2]), cxy, is_ego, where)


def _position(r: _Reader, el: ET.Element, where: str) -> m.Position:
    r.attrs(el, where, ())
    body = r.choice(el, where, ("LanePosition", "WorldPosition", "RelativeWorldPosition", "RelativeObjectPosition",
                                "RoadPosition", "RelativeRoadPosition", "RelativeLanePosition", "RoutePosition",
                                "GeoPosition", "TrajectoryPosition"))
    pw = f"{where}/{body.tag}"
    if body.tag == "LanePosition":
        r.attrs(body, pw, ("roadId", "laneId", "s", "offset"))
        r.children(body, pw, ("Orientation",))
        orient = r.one(body, pw, "Orientation", optional=True)
        if orient is not None:
            ow = f"{pw}/Orientation"
            r.attrs(orient, ow, ("type", "h", "p", "r"))
            if r.enum(orient, ow, "type", ("relative",), "relative", known=("absolute",)) != "relative" or \
                    any(r.number(orient, ow, k, 0.0) != 0.0 for k in ("h", "p", "r")):
                raise r.fail(ow, f"{SUBSET}: an entity on a lane heads along it (relative h = p = r = 0)")
        lane = r.raw(body, pw, "laneId")
        try:
            lane_id = int(lane)
        except ValueError:
            raise r.fail(f"{pw}@laneId", f"expected an OpenDRIVE lane id (a non-zero integer), got {lane!r}") from None
        if lane_id == 0:
            raise r.fail(f"{pw}@laneId", "lane 0 is the centre line, no lane to stand on")
        return m.LanePosition(r.raw(body, pw, "roadId"), lane_id, r.number(body, pw, "s", ge=0.0),
                              r.number(body, pw, "offset", 0.0), pw)
    if body.tag == "WorldPosition":
        r.attrs(body, pw, ("x", "y", "z", "h", "p", "r"))
        r.children(body, pw, ())
        for flat in ("z", "p", "r"):
            if r.number(body, pw, flat, 0.0) != 0.0:
                raise r.fail(f"{pw}@{flat}", f"{SUBSET}: rvd's world is flat ({flat} = 0)")
        h = r.number(body, pw, "h") if body.get("h") is not None else None
        return m.WorldPosition(r.number(body, pw, "x"), r.number(body, pw, "y"), h, pw)
    raise r.fail(pw, SUBSET)


def _dynamics(r: _Reader, el: ET.Element, where: str, dimensions: tuple[str, ...]) -> m.Dynamics:
    r.attrs(el, where, ("dynamicsShape", "value", "dynamicsDimension", "followingMode"))
    r.children(el, where, ())
    if el.get("followingMode") is not None:
        raise r.fail(f"{where}@followingMode", SUBSET)
    shape = r.enum(el, where, "dynamicsShape", _SHAPES)
    dim = r.enum(el, where, "dynamicsDimension", dimensions,
                 known=tuple(d for d in ("time", "rate", "distance") if d not in dimensions))
    value = r.number(el, where, "value", ge=0.0)
    if shape != "step" and value <= 0.0:
        raise r.fail(f"{where}@value", f"a {shape} transition needs a value > 0")
    return m.Dynamics(shape, dim, value)  # type: ignore[arg-type]


def _init_speed(r: _Reader, el: ET.Element, where: str) -> float:
    r.attrs(el, where, ())
    sa = r.choice(el, where, ("SpeedAction", "LongitudinalDistanceAction", "SpeedProfileAction"))
    if sa.tag != "SpeedAction":
        raise r.fail(f"{where}/{sa.tag}", SUBSET)
    action = _speed(r, sa, f"{where}/SpeedAction", None)
    if action.ref is not None or action.dynamics.shape != "step":
        raise r.fail(f"{where}/SpeedAction", f"{SUBSET} in Init: the speed at t = 0 is an AbsoluteTargetSpeed "
                     "with dynamicsShape step")
    return action.value


def _speed(r: _Reader, el: ET.Element, where: str, names: set[str] | None) -> m.SpeedAction:
    r.attrs(el, where, ())
    r.children(el, where, ("SpeedActionDynamics", "SpeedActionTarget"))
    dyn_el = r.one(el, where, "SpeedActionDynamics")
    target_el = r.one(el, where, "SpeedActionTarget")
    assert dyn_el is not None and target_el is not None
    dyn = _dynamics(r, dyn_el, f"{where}/SpeedActionDynamics", ("time", "rate", "distance"))
    tw = f"{where}/SpeedActionTarget"
    r.attrs(target_el, tw, ())
    target = r.choice(target_el, tw, ("AbsoluteTargetSpeed", "RelativeTargetSpeed"))
    tw = f"{tw}/{target.tag}"
    if target.tag == "AbsoluteTargetSpeed":
        r.attrs(target, tw, ("value",))
        r.children(target, tw, ())
        return m.SpeedAction(dyn, r.number(target, tw, "value", ge=0.0), None, None, False, where)
    r.attrs(target, tw, ("entityRef", "value", "speedTargetValueType", "continuous"))
    r.children(target, tw, ())
    ref = r.raw(target, tw, "entityRef")
    if names is not None and ref not in names:
        raise r.fail(f"{tw}@entityRef", f"no entity named {ref!r}")
    kind = r.enum(target, tw, "speedTargetValueType", ("delta", "factor"))
    return m.SpeedAction(dyn, r.number(target, tw, "value"), ref, kind,  # type: ignore[arg-type]
                         r.boolean(target, tw, "continuous", False), where)


def _story_action(r: _Reader, el: ET.Element, where: str, names: set[str]) -> m.Action:
    r.attrs(el, where, ())
    body = r.choice(el, where, ("LongitudinalAction", "LateralAction", "TeleportAction", "RoutingAction",
                                "ControllerAction", "VisibilityAction", "SynchronizeAction", "AppearanceAction",
                                "TrailerAction", "ActivateControllerAction"))
    bw = f"{where}/{body.tag}"
    r.attrs(body, bw, ())
    if body.tag == "LongitudinalAction":
        sa = r.choice(body, bw, ("SpeedAction", "LongitudinalDistanceAction", "SpeedProfileAction"))
        if sa.tag != "SpeedAction":
            raise r.fail(f"{bw}/{sa.tag}", SUBSET)
        return _speed(r, sa, f"{bw}/SpeedAction", names)
    if body.tag != "LateralAction":
        raise r.fail(bw, SUBSET)
    lat = r.choice(body, bw, ("LaneChangeAction", "LaneOffsetAction", "LateralDistanceAction"))
    lw = f"{bw}/{lat.tag}"
    if lat.tag == "LaneChangeAction":
        return _lane_change(r, lat, lw, names)
    if lat.tag == "LaneOffsetAction":
        return _lane_offset(r, lat, lw, names)
    raise r.fail(lw, SUBSET)


def _lane_change(r: _Reader, lat: ET.Element, lw: str, names: set[str]) -> m.LaneChangeAction:
    r.attrs(lat, lw, ("targetLaneOffset",))
    r.children(lat, lw, ("LaneChangeActionDynamics", "LaneChangeTarget"))
    dyn_el = r.one(lat, lw, "LaneChangeActionDynamics")
    tgt_el = r.one(lat, lw, "LaneChangeTarget")
    assert dyn_el is not None and tgt_el is not None
    dyn = _dynamics(r, dyn_el, f"{lw}/LaneChangeActionDynamics", ("time", "distance"))
    if dyn.shape == "step":
        raise r.fail(f"{lw}/LaneChangeActionDynamics@dynamicsShape=step", f"{SUBSET}: a lane change moves "
                     "sideways over a time or a distance (linear, cubic or sinusoidal)")
    tw = f"{lw}/LaneChangeTarget"
    r.attrs(tgt_el, tw, ())
    tgt = r.choice(tgt_el, tw, ("RelativeTargetLane", "AbsoluteTargetLane"))
    tw = f"{tw}/{tgt.tag}"
    r.children(tgt, tw, ())
    offset = r.number(lat, lw, "targetLaneOffset", 0.0)
    if tgt.tag == "RelativeTargetLane":
        r.attrs(tgt, tw, ("entityRef", "value"))
        ref = r.raw(tgt, tw, "entityRef")
        if ref not in names:
            raise r.fail(f"{tw}@entityRef", f"no entity named {ref!r}")
        return m.LaneChangeAction(dyn, r.integer(tgt, tw, "value"), ref, offset, lw)
    r.attrs(tgt, tw, ("value",))
    lane = r.integer(tgt, tw, "value")
    if lane == 0:
        raise r.fail(f"{tw}@value", "lane 0 is the centre line, no lane to drive in")
    return m.LaneChangeAction(dyn, lane, None, offset, lw)


def _lane_offset(r: _Reader, lat: ET.Element, lw: str, names: set[str]) -> m.LaneOffsetAction:
    r.attrs(lat, lw, ("continuous",))
    r.children(lat, lw, ("LaneOffsetActionDynamics", "LaneOffsetTarget"))
    dyn_el = r.one(lat, lw, "LaneOffsetActionDynamics")
    tgt_el = r.one(lat, lw, "LaneOffsetTarget")
    assert dyn_el is not None and tgt_el is not None
    dw = f"{lw}/LaneOffsetActionDynamics"
    r.attrs(dyn_el, dw, ("maxLateralAcc", "dynamicsShape"))
    r.children(dyn_el, dw, ())
    shape = r.enum(dyn_el, dw, "dynamicsShape", ("cubic", "sinusoidal"), known=("step", "linear"))
    acc = r.number(dyn_el, dw, "maxLateralAcc", gt=0.0)
    tw = f"{lw}/LaneOffsetTarget"
    r.attrs(tgt_el, tw, ())
    tgt = r.choice(tgt_el, tw, ("AbsoluteTargetLaneOffset", "RelativeTargetLaneOffset"))
    tw = f"{tw}/{tgt.tag}"
    r.children(tgt, tw, ())
    ref = None
    if tgt.tag == "RelativeTargetLaneOffset":
        r.attrs(tgt, tw, ("entityRef", "value"))
        ref = r.raw(tgt, tw, "entityRef")
        if ref not in names:
            raise r.fail(f"{tw}@entityRef", f"no entity named {ref!r}")
    else:
        r.attrs(tgt, tw, ("value",))
    return m.LaneOffsetAction(shape, acc, r.number(tgt, tw, "value"), ref,  # type: ignore[arg-type]
                              r.boolean(lat, lw, "continuous"), lw)


def _condition(r: _Reader, el: ET.Element, where: str, names: set[str]) -> m.Condition:
    r.attrs(el, where, ("name", "delay", "conditionEdge"))
    edge = r.enum(el, where, "conditionEdge", ("none", "rising", "falling", "risingOrFalling"))
    delay = r.number(el, where, "delay", 0.0, ge=0.0)
    body = r.choice(el, where, ("ByValueCondition", "ByEntityCondition"))
    bw = f"{where}/{body.tag}"
    r.attrs(body, bw, ())
    kind: m.ConditionKind
    if body.tag == "ByValueCondition":
        c = r.choice(body, bw, ("SimulationTimeCondition", "ParameterCondition", "TimeOfDayCondition",
                                "StoryboardElementStateCondition", "UserDefinedValueCondition",
                                "TrafficSignalCondition", "TrafficSignalControllerCondition", "VariableCondition"))
        cw = f"{bw}/{c.tag}"
        if c.tag != "SimulationTimeCondition":
            raise r.fail(cw, SUBSET)
        r.attrs(c, cw, ("value", "rule"))
        r.children(c, cw, ())
        kind = m.SimulationTimeCondition(r.number(c, cw, "value"), r.enum(c, cw, "rule", _RULES))  # type: ignore[arg-type]
        return m.Condition(el.get("name", ""), delay, edge, kind, where)  # type: ignore[arg-type]
    return m.Condition(el.get("name", ""), delay, edge, _entity_condition(r, body, bw, names),  # type: ignore[arg-type]
                       where)


def _entity_condition(r: _Reader, body: ET.Element, bw: str, names: set[str]) -> m.ConditionKind:
    """A ByEntityCondition: its triggering entities and its one EntityCondition."""
    kind: m.ConditionKind
    r.children(body, bw, ("TriggeringEntities", "EntityCondition"))
    te = r.one(body, bw, "TriggeringEntities")
    ec = r.one(body, bw, "EntityCondition")
    assert te is not None and ec is not None
    tw = f"{bw}/TriggeringEntities"
    r.attrs(te, tw, ("triggeringEntitiesRule",))
    rule_all = r.enum(te, tw, "triggeringEntitiesRule", ("any", "all")) == "all"
    triggering = r.entity_refs(te, tw, names)
    if not triggering:
        raise r.fail(tw, "no EntityRef")
    ew = f"{bw}/EntityCondition"
    r.attrs(ec, ew, ())
    c = r.choice(ec, ew, ("RelativeDistanceCondition", "TimeHeadwayCondition", "ReachPositionCondition",
                          "EndOfRoadCondition", "CollisionCondition", "OffroadCondition", "TimeToCollisionCondition",
                          "AccelerationCondition", "StandStillCondition", "SpeedCondition", "RelativeSpeedCondition",
                          "TraveledDistanceCondition", "DistanceCondition", "RelativeClearanceCondition",
                          "AngleCondition", "RelativeAngleCondition"))
    cw = f"{ew}/{c.tag}"
    r.children(c, cw, ("Position",) if c.tag == "ReachPositionCondition" else ())
    trig = tuple(triggering)
    if c.tag == "ReachPositionCondition":
        r.attrs(c, cw, ("tolerance",))
        pos_el = r.one(c, cw, "Position")
        assert pos_el is not None
        kind = m.ReachPositionCondition(trig, rule_all, _position(r, pos_el, f"{cw}/Position"),
                                        r.number(c, cw, "tolerance", gt=0.0))
    elif c.tag in ("RelativeDistanceCondition", "TimeHeadwayCondition"):
        extra = ("alongRoute",) if c.tag == "TimeHeadwayCondition" else ()
        r.attrs(c, cw, ("entityRef", "freespace", "relativeDistanceType", "value", "rule", "coordinateSystem",
                        *extra))
        if c.get("coordinateSystem") is not None:
            r.enum(c, cw, "coordinateSystem", ("entity",), known=("lane", "road", "trajectory"))
        ref = r.raw(c, cw, "entityRef")
        if ref not in names:
            raise r.fail(f"{cw}@entityRef", f"no entity named {ref!r}")
        if c.tag == "RelativeDistanceCondition":
            dtype = r.enum(c, cw, "relativeDistanceType", tuple(_DISTANCE_TYPES), known=("inertial",))
        elif c.get("relativeDistanceType") is not None:
            dtype = r.enum(c, cw, "relativeDistanceType", tuple(_DISTANCE_TYPES))
        else:  # OpenSCENARIO 1.0: alongRoute true measures along the road, false straight
            dtype = "longitudinal" if r.boolean(c, cw, "alongRoute", True) else "euclidianDistance"
        cls = m.RelativeDistanceCondition if c.tag == "RelativeDistanceCondition" else m.TimeHeadwayCondition
        kind = cls(trig, rule_all, ref, _DISTANCE_TYPES[dtype], r.boolean(c, cw, "freespace"),  # type: ignore[arg-type]
                   r.number(c, cw, "value", ge=0.0), r.enum(c, cw, "rule", _RULES))
    else:
        raise r.fail(cw, SUBSET)
    return kind


# ----------------------------------------------------------------------------- cross checks

def _check_positions(r: _Reader, sc: m.OpenScenario) -> None:
    """LanePositions against the OpenDRIVE file (road, s, lane, lane type), and entities whose Init
    places them on one lane over each other (the backend checks every pair again in the world)."""
    lane_positions = [(i.path + "/TeleportAction/Position/LanePosition", i.position) for i in sc.init
                      if isinstance(i.position, m.LanePosition)]
    # ReachPositionConditions' positions, wherever they are
    if sc.road_network is None:
        if lane_positions:
            raise r.fail(lane_positions[0][0], "a LanePosition needs RoadNetwork/LogicFile (an OpenDRIVE file)")
        return
    try:
        roads = read_roads(sc.road_network)
    except OpenDriveError as exc:
        raise r.fail("RoadNetwork/LogicFile", str(exc)) from None
    for _, pos in lane_positions:
        check_lane_position(r, roads, pos)
    ego_size = (4.6, 1.85)  # sim.actors.EGO_SIZE_M: the rig's ego keeps its own size
    placed = []
    for init in sc.init:
        if not isinstance(init.position, m.LanePosition):
            continue
        ent = sc.entity(init.entity)
        length, width = ego_size if ent.is_ego else ent.size_m[:2]
        p = init.position
        forward = 1.0 if p.lane_id < 0 else -1.0  # lanes right of the reference line drive along s
        centre_s = p.s + forward * ent.centre_m[0]
        placed.append((init, p, centre_s, length, width))
    for i, (ia, pa, sa, la, wa) in enumerate(placed):
        for ib, pb, sb, lb, wb in placed[i + 1:]:
            if (pa.road_id, pa.lane_id) != (pb.road_id, pb.lane_id):
                continue
            if abs(sa - sb) < (la + lb) / 2 and abs(pa.offset - pb.offset) < (wa + wb) / 2:
                raise r.fail(f"{ib.path}/PrivateAction/TeleportAction", f"{ib.entity!r} starts overlapping "
                             f"{ia.entity!r} (road {pa.road_id} lane {pa.lane_id}, s {pa.s} and {pb.s})")


def check_lane_position(r: _Reader, roads: dict[str, Road], pos: m.LanePosition) -> None:
    road = roads.get(pos.road_id)
    if road is None:
        raise r.fail(f"{pos.path}@roadId", f"no road {pos.road_id!r} in the OpenDRIVE file "
                     f"(roads: {', '.join(sorted(roads)) or 'none'})")
    if pos.s > road.length_m:
        raise r.fail(f"{pos.path}@s", f"s = {pos.s} is beyond road {pos.road_id}'s end ({road.length_m} m)")
    section = road.section_at(pos.s)
    kind = section.lanes.get(pos.lane_id)
    if kind is None:
        raise r.fail(f"{pos.path}@laneId", f"road {pos.road_id} has no lane {pos.lane_id} at s = {pos.s} "
                     f"(lanes: {', '.join(str(k) for k in sorted(section.lanes))})")
    if kind not in DRIVABLE_LANE_TYPES:
        raise r.fail(f"{pos.path}@laneId", f"lane {pos.lane_id} of road {pos.road_id} at s = {pos.s} is a "
                     f"{kind!r} lane, which SUMO does not drive on")


def uses_lane_positions(sc: m.OpenScenario) -> bool:
    """Whether any Position of the file (Init, ReachPositionConditions) is a LanePosition."""
    triggers = [sc.stop] + [t for st in sc.stories for a in st.acts for t in (a.start, a.stop)] + \
        [ev.start for st in sc.stories for a in st.acts for g in a.groups for mn in g.maneuvers for ev in mn.events]
    reach = [c.kind.position for t in triggers for grp in t.groups for c in grp
             if isinstance(c.kind, m.ReachPositionCondition)]
    return any(isinstance(p, m.LanePosition) for p in [i.position for i in sc.init] + reach)


def load_openscenario(path: str | Path, overrides: Mapping[str, Any] | None = None, *,
                      display: str | None = None) -> m.OpenScenario:
    """Parse and validate the .xosc at ``path`` with parameter ``overrides``; ``display`` is how errors
    name the file (default: its name). Raises :class:`OpenScenarioError`, one line."""
    path = Path(path)
    return _Parser(path, display or path.name, overrides or {}).parse()
