"""OpenSCENARIO's parser and validator (sim.openscenario, docs/openscenario.md): the subset read, the
parameters, and every refusal one line naming the file and the element, exit 2 through the CLI with
nothing written. No simulator runs here except in the one test of overlaps only SUMO can see.

The helpers (a straight OpenDRIVE road, .xosc and scenario writers) serve test_openscenario_run.py too.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest

import sim.openscenario.model as m
from harness.scenario import load_scenario
from rvd.cli import main
from rvd.errors import ConfigError
from sim.openscenario import SUBSET, OpenScenarioError, load_openscenario

REPO = Path(__file__).resolve().parents[2]

#: A straight road "1" along +x from (0, 0), 1000 m, three 3.5 m lanes each way (right lanes -1..-3 at
#: y = -1.75, -5.25, -8.75 drive along +x), one lane section: every SUMO lane has its geometric length.
STRAIGHT_XODR = """<?xml version="1.0" encoding="UTF-8"?>
<OpenDRIVE>
  <header revMajor="1" revMinor="4" name="straight" version="1.0"/>
  <road name="straight" length="1000.0" id="1" junction="-1">
    <link/>
    <type s="0.0" type="motorway"><speed max="33.33" unit="m/s"/></type>
    <planView><geometry s="0.0" x="0.0" y="0.0" hdg="0.0" length="1000.0"><line/></geometry></planView>
    <lanes>
      <laneSection s="0.0">
        <left>{left}</left>
        <center><lane id="0" type="none" level="false"/></center>
        <right>{right}</right>
      </laneSection>
    </lanes>
  </road>
</OpenDRIVE>
"""
_LANE = ('<lane id="{i}" type="driving" level="false"><width sOffset="0" a="3.5" b="0" c="0" d="0"/>'
         '<speed sOffset="0" max="33.33" unit="m/s"/></lane>')


def write_road(folder: Path) -> Path:
    path = folder / "straight.xodr"
    path.write_text(STRAIGHT_XODR.format(left="".join(_LANE.format(i=i) for i in (3, 2, 1)),
                                         right="".join(_LANE.format(i=i) for i in (-1, -2, -3))))
    return path


def vehicle(name: str, length: float = 4.5, category: str = "car") -> str:
    return f"""<ScenarioObject name="{name}"><Vehicle name="{name}" vehicleCategory="{category}">
      <BoundingBox><Center x="0" y="0" z="0.75"/><Dimensions width="1.8" length="{length}" height="1.5"/></BoundingBox>
      <Performance maxSpeed="60" maxAcceleration="5" maxDeceleration="9"/><Axles/><Properties/>
    </Vehicle></ScenarioObject>"""


def lane_init(name: str, lane: int, s: float | str, speed: float | str | None) -> str:
    speed_xml = "" if speed is None else f"""<PrivateAction><LongitudinalAction><SpeedAction>
        <SpeedActionDynamics dynamicsShape="step" value="0" dynamicsDimension="time"/>
        <SpeedActionTarget><AbsoluteTargetSpeed value="{speed}"/></SpeedActionTarget></SpeedAction>
        </LongitudinalAction></PrivateAction>"""
    return f"""<Private entityRef="{name}"><PrivateAction><TeleportAction><Position>
        <LanePosition roadId="1" laneId="{lane}" s="{s}" offset="0"/></Position></TeleportAction></PrivateAction>
        {speed_xml}</Private>"""


def story(actor: str, action: str, trigger: str, name: str = "s") -> str:
    return f"""<Story name="{name}"><Act name="a"><ManeuverGroup name="g" maximumExecutionCount="1">
        <Actors selectTriggeringEntities="false"><EntityRef entityRef="{actor}"/></Actors>
        <Maneuver name="m"><Event name="e" priority="overwrite"><Action name="a">
          <PrivateAction>{action}</PrivateAction></Action>
          <StartTrigger><ConditionGroup>{trigger}</ConditionGroup></StartTrigger></Event></Maneuver>
      </ManeuverGroup></Act></Story>"""


def time_condition(t: float | str, rule: str = "greaterOrEqual") -> str:
    return f"""<Condition name="t" delay="0" conditionEdge="none"><ByValueCondition>
        <SimulationTimeCondition value="{t}" rule="{rule}"/></ByValueCondition></Condition>"""


def speed_action(target: float | str, shape: str, value: float | str, dimension: str) -> str:
    return f"""<LongitudinalAction><SpeedAction>
        <SpeedActionDynamics dynamicsShape="{shape}" value="{value}" dynamicsDimension="{dimension}"/>
        <SpeedActionTarget><AbsoluteTargetSpeed value="{target}"/></SpeedActionTarget></SpeedAction>
        </LongitudinalAction>"""


def xosc(entities: str, init: str, stories: str = "", parameters: str = "", road: str = "straight.xodr",
         extra: str = "") -> str:
    return textwrap.dedent(f"""<?xml version="1.0" encoding="UTF-8"?>
    <OpenSCENARIO>
      <FileHeader revMajor="1" revMinor="1" date="2025-01-01T00:00:00" description="test" author="rvd"/>
      <ParameterDeclarations>{parameters}</ParameterDeclarations>
      {extra}
      <RoadNetwork><LogicFile filepath="{road}"/></RoadNetwork>
      <Entities>{entities}</Entities>
      <Storyboard><Init><Actions>{init}</Actions></Init>{stories}<StopTrigger/></Storyboard>
    </OpenSCENARIO>""")


def write_case(folder: Path, text: str, *, name: str = "case", parameters: str = "", duration_s: float = 2.0,
               target_speed: float = 20.0) -> Path:
    """An .xosc and a scenario TOML on the straight road in ``folder``; returns the TOML."""
    write_road(folder)
    (folder / f"{name}.xosc").write_text(text)
    toml = folder / f"{name}.toml"
    toml.write_text(textwrap.dedent(f"""\
        name = "{name}"
        description = "OpenSCENARIO test case"
        seed = 1
        duration_s = {duration_s}
        [traffic]
        backend = "sumo"
        [traffic.sumo]
        network = "opendrive"
        net_file = "straight.xodr"
        openscenario = "{name}.xosc"
        vehicles_per_hour = 0.0
        [traffic.sumo.openscenario_parameters]
        {parameters}
        [ego]
        target_speed_mps = {target_speed}
        [world]
        trees_per_km = 0.0
        poles_per_km = 0.0
        signs_per_km = 0.0
        [rig]
        scale = 0.25
        [recording]
        render_frames = "selected"
        """))
    return toml


BASE_ENTITIES = vehicle("Ego") + vehicle("Lead")
BASE_INIT = lane_init("Ego", -2, 50, 20) + lane_init("Lead", -2, 100, 20)


def _refusal(tmp_path: Path, text: str) -> str:
    write_road(tmp_path)
    path = tmp_path / "bad.xosc"
    path.write_text(text)
    with pytest.raises(OpenScenarioError) as info:
        load_openscenario(path)
    line = str(info.value)
    assert "\n" not in line and line.startswith("bad.xosc: ")
    return line


# ----------------------------------------------------------------------------- the subset

def test_the_shipped_examples_parse_with_their_catalog_and_parameters():
    cut = load_openscenario(REPO / "scenarios" / "openscenario" / "cut-in.xosc", {"CutInDistance": 35.0})
    assert cut.parameters["CutInDistance"] == 35.0
    assert [e.name for e in cut.entities] == ["Ego", "Cutter"] and cut.ego is not None and cut.ego.name == "Ego"
    # the catalog entry's Length parameter, assigned by the reference
    assert cut.entity("Cutter").size_m == (4.8, 1.8, 1.5) and cut.entity("Ego").size_m[0] == 4.5
    cutter = next(i for i in cut.init if i.entity == "Cutter")
    assert isinstance(cutter.position, m.LanePosition) and cutter.position.s == 100.0 + 35.0 - 6.0  # ${...}
    assert [s.role for s in cut.sources] == ["openscenario", "openscenario_catalog"]
    assert load_openscenario(REPO / "scenarios" / "openscenario" / "stopped-vehicle.xosc").stories == ()
    braking = load_openscenario(REPO / "scenarios" / "openscenario" / "braking-lead.xosc")
    action = braking.stories[0].acts[0].groups[0].maneuvers[0].events[0].actions[0]
    assert isinstance(action, m.SpeedAction) and action.dynamics == m.Dynamics("linear", "rate", 4.0)


def test_an_element_outside_the_subset_is_refused_in_one_line_naming_file_and_element(tmp_path):
    routing = '<RoutingAction><AssignRouteAction><Route name="r" closed="false"/></AssignRouteAction></RoutingAction>'
    line = _refusal(tmp_path, xosc(BASE_ENTITIES, BASE_INIT, story("Lead", routing, time_condition(1.0))))
    assert line == ("bad.xosc: Storyboard/Story[s]/Act[a]/ManeuverGroup[g]/Maneuver[m]/Event[e]/Action[a]/"
                    f"PrivateAction/RoutingAction: {SUBSET}")


@pytest.mark.parametrize(("change", "element"), [
    (('<SimulationTimeCondition value="1.0" rule="greaterOrEqual"/>', '<SpeedCondition value="1" rule="lessThan"/>'),
     "ByValueCondition/SpeedCondition"),
    (('<Axles/>', '<Axles/><Unknown/>'), "Entities/ScenarioObject[Ego]/Vehicle/Unknown"),
    (('vehicleCategory="car"', 'vehicleCategory="train"'), "Vehicle@vehicleCategory=train"),
    (('dynamicsShape="linear"', 'dynamicsShape="linear" followingMode="follow"'), "SpeedActionDynamics@followingMode"),
    (('<ParameterDeclarations></ParameterDeclarations>',
      '<ParameterDeclarations></ParameterDeclarations><CatalogLocations><ControllerCatalog/></CatalogLocations>'),
     "CatalogLocations/ControllerCatalog"),
    (('maximumExecutionCount="1"', 'maximumExecutionCount="2"'), "ManeuverGroup[g]@maximumExecutionCount=2"),
    (('<StopTrigger/>', '<StopTrigger/><Story name="x"><Act name="y"><ManeuverGroup name="z" maximumExecutionCount="1">'
      '<Actors selectTriggeringEntities="false"><EntityRef entityRef="Lead"/></Actors><Maneuver name="w"><Event '
      'name="v" priority="overwrite"><Action name="u"><GlobalAction/></Action></Event></Maneuver></ManeuverGroup>'
      '</Act></Story>'), "Action[u]/GlobalAction"),
])
def test_more_elements_outside_the_subset_are_refused(tmp_path, change, element):
    text = xosc(BASE_ENTITIES, BASE_INIT, story("Lead", speed_action(10, "linear", 2, "rate"), time_condition(1.0)))
    old, new = change
    assert old in text
    line = _refusal(tmp_path, text.replace(old, new, 1))
    assert element in line and SUBSET in line


@pytest.mark.parametrize(("text", "want"), [
    ("<OpenSCENARIO><FileHeader", "bad.xosc: -: not well-formed XML"),
    (xosc(BASE_ENTITIES, BASE_INIT, road="nowhere.xodr"), "bad.xosc: RoadNetwork/LogicFile@filepath: file not found"),
    (xosc(BASE_ENTITIES, lane_init("Ego", -2, 50, 20)), "bad.xosc: Storyboard/Init/Actions: entity 'Lead' has no"),
    (xosc(BASE_ENTITIES, BASE_INIT.replace('s="100"', 's="$Far"')), "unknown parameter $Far"),
    (xosc(BASE_ENTITIES, BASE_INIT.replace('laneId="-2" s="100"', 'laneId="-4" s="100"')),
     "LanePosition@laneId: road 1 has no lane -4 at s = 100.0"),
    (xosc(BASE_ENTITIES, BASE_INIT.replace('s="100"', 's="1200"')), "s = 1200.0 is beyond road 1's end"),
    (xosc(BASE_ENTITIES, BASE_INIT + "", story("Ego", speed_action(10, "linear", 2, "rate"), time_condition(1.0))),
     "Actors/EntityRef[Ego]: the ego is driven by SUMO's driver model"),
    (xosc(BASE_ENTITIES, BASE_INIT.replace('s="100"', 's="52"')),
     "Private[Lead]/PrivateAction/TeleportAction: 'Lead' starts overlapping 'Ego'"),
])
def test_a_bad_file_is_one_line_naming_file_and_element(tmp_path, text, want):
    assert want in _refusal(tmp_path, text)


def test_parameters_references_expressions_and_overrides(tmp_path):
    params = ('<ParameterDeclaration name="Gap" parameterType="double" value="30"/>'
              '<ParameterDeclaration name="Speed" parameterType="integer" value="20"/>')
    text = xosc(BASE_ENTITIES, lane_init("Ego", -2, 50, "$Speed") + lane_init("Lead", -2, "${50 + $Gap * 2}", 20),
                parameters=params)
    write_road(tmp_path)
    (tmp_path / "p.xosc").write_text(text)
    sc = load_openscenario(tmp_path / "p.xosc")
    lead = next(i for i in sc.init if i.entity == "Lead")
    assert isinstance(lead.position, m.LanePosition) and lead.position.s == 110.0 and sc.parameters == {"Gap": 30.0,
                                                                                                         "Speed": 20}
    sc = load_openscenario(tmp_path / "p.xosc", {"Gap": 40.0, "Speed": 15})
    lead = next(i for i in sc.init if i.entity == "Lead")
    assert lead.position.s == 130.0 and next(i for i in sc.init if i.entity == "Ego").speed_mps == 15.0
    with pytest.raises(OpenScenarioError) as info:
        load_openscenario(tmp_path / "p.xosc", {"Nope": 1.0})
    assert info.value.parameter == "Nope"
    assert "no parameter 'Nope' to override (declared: Gap, Speed)" in str(info.value)
    with pytest.raises(OpenScenarioError) as info:
        load_openscenario(tmp_path / "p.xosc", {"Speed": 2.5})
    assert info.value.parameter == "Speed" and "not a value of type integer" in str(info.value)


def test_the_ego_is_the_entity_named_ego_or_hero(tmp_path):
    write_road(tmp_path)
    (tmp_path / "h.xosc").write_text(xosc(vehicle("hero") + vehicle("Lead"), lane_init("hero", -2, 50, 20)
                                          + lane_init("Lead", -2, 100, 20)))
    assert load_openscenario(tmp_path / "h.xosc").ego.name == "hero"
    (tmp_path / "n.xosc").write_text(xosc(vehicle("A") + vehicle("B"), lane_init("A", -2, 50, 20)
                                          + lane_init("B", -2, 100, 20)))
    assert load_openscenario(tmp_path / "n.xosc").ego is None
    (tmp_path / "two.xosc").write_text(xosc(vehicle("Ego") + vehicle("hero"), lane_init("Ego", -2, 50, 20)
                                            + lane_init("hero", -2, 100, 20)))
    with pytest.raises(OpenScenarioError, match="more than one entity is named as the ego: Ego, hero"):
        load_openscenario(tmp_path / "two.xosc")


# ----------------------------------------------------------------------------- through the scenario and the CLI

def test_an_unknown_parameter_override_is_exit_2_one_line_and_nothing_written(tmp_path, capsys):
    toml = write_case(tmp_path, xosc(BASE_ENTITIES, BASE_INIT), parameters="Nope = 3.0")
    out = tmp_path / "drive"
    assert main(["simulate", str(toml), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert err.endswith("case.toml: traffic.sumo.openscenario_parameters.Nope: no parameter 'Nope' to override "
                        "(declared: none) in case.xosc")
    assert not out.exists() and not Path(f"{out}.partial").exists()


def test_a_refused_element_stops_the_cli_before_anything_runs(tmp_path, capsys):
    routing = "<RoutingAction/>"
    toml = write_case(tmp_path, xosc(BASE_ENTITIES, BASE_INIT, story("Lead", routing, time_condition(1.0))))
    assert main(["traffic", str(toml)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.endswith(f"case.xosc: Storyboard/Story[s]/Act[a]/ManeuverGroup[g]/"
                                                       f"Maneuver[m]/Event[e]/Action[a]/PrivateAction/RoutingAction: "
                                                       f"{SUBSET}")
    assert main(["scenarios", "--check", str(toml)]) == 2


def test_scenario_keys_of_an_xosc(tmp_path):
    toml = write_case(tmp_path, xosc(BASE_ENTITIES, BASE_INIT))
    scenario = load_scenario(toml)
    assert Path(scenario.traffic.sumo.openscenario).is_absolute()
    sumo = scenario.to_dict()["traffic"]["sumo"]
    assert sumo["openscenario"] == "case.xosc" and sumo["openscenario_parameters"] == {}
    assert [s["role"] for s in scenario.sources()] == ["network", "openscenario"]
    assert scenario.sources()[1]["file"] == "case.xosc" and len(scenario.sources()[1]["sha256"]) == 64
    # a LanePosition needs the .xosc's own OpenDRIVE file as the network
    text = toml.read_text().replace('network = "opendrive"\nnet_file = "straight.xodr"\n', 'network = "highway"\n')
    toml.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_scenario(toml)
    assert "traffic.sumo.openscenario: case.xosc places entities on the lanes of straight.xodr" in str(info.value)


def test_a_spec_sweeps_an_xosc_parameter_by_its_dotted_key(tmp_path):
    from harness.generation_spec import load_spec
    from harness.stress import load_stress_spec

    plan = load_stress_spec(REPO / "specs" / "stress" / "osc-stopped-distance.toml")
    assert [u.scenario.openscenario_parameters()["StopDistance"] for u in plan.generation.units] == [150.0, 200.0,
                                                                                                      250.0]
    spec = tmp_path / "gen.toml"
    spec.write_text(f'[[drives]]\nscenario = "{REPO / "scenarios" / "osc-cut-in.toml"}"\nseeds = [1]\n'
                    '[drives.matrix]\n"traffic.sumo.openscenario_parameters.CutInDistanse" = [10.0, 30.0]\n')
    with pytest.raises(ConfigError) as info:
        load_spec(spec)
    assert str(info.value).startswith(f"{spec}: drives[0].matrix.traffic.sumo.openscenario_parameters.CutInDistanse: "
                                      "no parameter 'CutInDistanse' to override")
