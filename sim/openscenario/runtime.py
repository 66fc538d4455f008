"""The storyboard, run tick by tick: triggers evaluated, actions turned into speed and sideways commands.

Simulator-agnostic: :class:`StoryRunner` reads each tick's entity states (:class:`EntityState`) and
commands a :class:`World` (``sim.openscenario.sumo.SumoWorld`` under SUMO). At tick k (t_k = k x tick,
from integer nanoseconds) it evaluates every condition on the state at t_k, starts and stops acts and
events, and commands each scripted entity's speed and sideways move for the step to t_{k+1}: a
speed profile ``v(t)`` is commanded as ``v(t_{k+1})``, which SUMO's Euler step then drives over the
step, so the speed reported at tick k+1 is the profile's there (docs/openscenario.md, "Timing").

Shapes ``f(tau)`` for ``tau`` in [0, 1]: step 1, linear ``tau``, cubic ``3 tau^2 - 2 tau^3``, sinusoidal
``(1 - cos(pi tau)) / 2``. Durations: a speed change over ``time`` takes its value; over ``rate``,
``|v1 - v0| / rate`` (for every shape: the mean rate); over ``distance`` D, ``2 D / (v0 + v1)`` (the
symmetric shapes' mean speed is the mean of the ends). A lane change over a distance takes
``D / v`` at its start speed. A lane offset's duration is the one at which its shape's peak lateral
acceleration is ``maxLateralAcc``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

import sim.openscenario.model as m

#: Bounds of a scripted entity's sideways motion: the sublane model's limits of its SUMO vehicle
#: type (``sim.openscenario.sumo``: maxSpeedLat, lcAccelLat). A lateral action whose profile needs
#: more is refused when it starts (the linear shape's acceleration is its speed step over one tick).
MAX_SPEED_LAT_MPS = 5.0
MAX_ACCEL_LAT_MPS2 = 20.0
#: A scripted entity's speed never exceeds this (its SUMO vehicle type's maxSpeed), m/s.
MAX_SPEED_MPS = 70.0


class ScriptError(ValueError):
    """An action cannot run as written (found only when it starts); ``str`` is ``FILE: ELEMENT: REASON``."""


@dataclass(frozen=True)
class EntityState:
    """One entity at a tick, world frame: ``x``, ``y`` its reference point (the bounding box's centre
    less its Center offset), ``yaw`` rad, ``speed`` m/s, the box's ``length``/``width`` and the centre's
    offset ``centre`` (x forward, y left) from the reference point."""

    x: float
    y: float
    yaw: float
    speed: float
    length: float
    width: float
    centre: tuple[float, float]

    def box_centre(self) -> np.ndarray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        cx, cy = self.centre
        return np.array([self.x + c * cx - s * cy, self.y + s * cx + c * cy])

    def corners(self) -> np.ndarray:
        """(4, 2) corners of the footprint, counter-clockwise."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        hl, hw = self.length / 2, self.width / 2
        local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
        return self.box_centre() + local @ np.array([[c, s], [-s, c]])


class World(Protocol):
    """What the runner needs of the simulator (``sim.openscenario.sumo.SumoWorld``)."""

    def set_speed(self, name: str, speed_mps: float) -> None:
        """Drive ``name`` at this speed over the coming step (and after it, until told otherwise)."""
        ...

    def move_sideways(self, name: str, metres: float) -> None:
        """Move ``name`` this far to the left of its travel (negative: right) over the coming step."""
        ...

    def moved_sideways(self, name: str) -> float | None:
        """How far ``name`` moved left over the step just made, or None where that cannot be measured
        (it changed lanes' edge: then the runner counts the move it commanded)."""
        ...

    def lane_offset(self, name: str) -> float:
        """``name``'s offset from its lane's centre, metres left of its travel."""
        ...

    def t_sign(self, name: str) -> float:
        """+1 where ``name``'s lane runs along its road's reference line (OpenDRIVE's t axis points to
        its left), -1 where it runs against it."""
        ...

    def lane_change_distance(self, name: str, action: m.LaneChangeAction, ref: str | None) -> float:
        """Metres left of ``name``'s travel to the target lane's centre plus the action's offset."""
        ...

    def position_xy(self, position: m.Position) -> tuple[float, float]:
        """A Position in the world frame."""
        ...


def shape(name: str, tau: float) -> float:
    """The transition shape at ``tau`` (clipped to [0, 1])."""
    tau = min(max(tau, 0.0), 1.0)
    if name == "step":
        return 1.0
    if name == "linear":
        return tau
    if name == "cubic":
        return tau * tau * (3.0 - 2.0 * tau)
    return 0.5 * (1.0 - math.cos(math.pi * tau))


#: Peak of f'(tau) and of f''(tau) per shape (the linear shape's acceleration is a step: None).
_PEAK_SPEED = {"linear": 1.0, "cubic": 1.5, "sinusoidal": math.pi / 2}
_PEAK_ACCEL = {"linear": None, "cubic": 6.0, "sinusoidal": math.pi ** 2 / 2}


def compare(value: float, rule: str, threshold: float) -> bool:
    if rule == "greaterThan":
        return value > threshold
    if rule == "lessThan":
        return value < threshold
    if rule == "greaterOrEqual":
        return value >= threshold
    if rule == "lessOrEqual":
        return value <= threshold
    if rule == "equalTo":
        return abs(value - threshold) <= 1e-9 * max(1.0, abs(threshold))
    return abs(value - threshold) > 1e-9 * max(1.0, abs(threshold))


def boxes_overlap(a: EntityState, b: EntityState) -> bool:
    """Whether two footprints overlap (separating axes of both rectangles)."""
    pa, pb = a.corners(), b.corners()
    for poly in (pa, pb):
        for i in range(4):
            edge = poly[(i + 1) % 4] - poly[i]
            axis = np.array([-edge[1], edge[0]])
            ra, rb = pa @ axis, pb @ axis
            if ra.max() <= rb.min() or rb.max() <= ra.min():
                return False
    return True


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    t = float(np.clip(np.dot(p - a, ab) / max(float(np.dot(ab, ab)), 1e-12), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + t * ab)))


def box_distance(a: EntityState, b: EntityState) -> float:
    """The least distance between two footprints (0 where they overlap)."""
    if boxes_overlap(a, b):
        return 0.0
    pa, pb = a.corners(), b.corners()
    return min(min(_segment_distance(p, q[i], q[(i + 1) % 4]) for p in ps for i in range(4))
               for ps, q in ((pa, pb), (pb, pa)))


def relative_distance(trig: EntityState, ref: EntityState, kind: str, freespace: bool) -> float:
    """RelativeDistanceCondition's distance from ``trig`` to ``ref`` in ``trig``'s frame (coordinate
    system "entity"): longitudinal along its heading, lateral across it, euclidean straight; between
    reference points, or (``freespace``) between the bounding boxes. Never negative."""
    if kind == "euclidean":
        if freespace:
            return box_distance(trig, ref)
        return float(math.hypot(ref.x - trig.x, ref.y - trig.y))
    c, s = math.cos(trig.yaw), math.sin(trig.yaw)
    axis = np.array([c, s]) if kind == "longitudinal" else np.array([-s, c])
    if not freespace:
        return abs(float(np.dot([ref.x - trig.x, ref.y - trig.y], axis)))
    gap = abs(float(np.dot(ref.box_centre() - trig.box_centre(), axis)))

    def extent(e: EntityState) -> float:
        dc, ds = math.cos(e.yaw), math.sin(e.yaw)
        return abs(e.length / 2 * (dc * axis[0] + ds * axis[1])) + abs(e.width / 2 * (-ds * axis[0] + dc * axis[1]))

    return max(0.0, gap - extent(trig) - extent(ref))


# ----------------------------------------------------------------------------- conditions

@dataclass
class _ConditionRun:
    cond: m.Condition
    raw: list[bool] = field(default_factory=list)   # the condition's value at each tick so far
    value: bool = False                             # after delay and edge, at this tick


class _Conditions:
    """Every condition of the file, evaluated at every tick from t = 0 (histories for delays and edges)."""

    def __init__(self, runner: StoryRunner) -> None:
        self.runner = runner
        self.runs: dict[int, _ConditionRun] = {}

    def add(self, trigger: m.Trigger) -> None:
        for group in trigger.groups:
            for cond in group:
                self.runs.setdefault(id(cond), _ConditionRun(cond))

    def update(self, k: int, states: dict[str, EntityState]) -> None:
        tick_s = self.runner.tick_s
        for run in self.runs.values():
            run.raw.append(self._value(run.cond.kind, k, states))
            lag = round(run.cond.delay_s / tick_s)
            cur = run.raw[k - lag] if k - lag >= 0 else False
            # no edge at the first evaluation: the value before it is taken to be the same
            prev = run.raw[k - lag - 1] if k - lag - 1 >= 0 else cur
            edge = run.cond.edge
            run.value = (cur if edge == "none" else (cur and not prev) if edge == "rising" else
                         (prev and not cur) if edge == "falling" else cur != prev)

    def fires(self, trigger: m.Trigger) -> bool:
        return any(all(self.runs[id(c)].value for c in group) for group in trigger.groups)

    def _value(self, kind: m.ConditionKind, k: int, states: dict[str, EntityState]) -> bool:
        if isinstance(kind, m.SimulationTimeCondition):
            return compare(self.runner.time_s(k), kind.rule, kind.value)
        results = []
        for name in kind.triggering:
            trig = states.get(name)
            if trig is None:
                results.append(False)
                continue
            if isinstance(kind, m.ReachPositionCondition):
                x, y = self.runner.world.position_xy(kind.position)
                results.append(math.hypot(trig.x - x, trig.y - y) <= kind.tolerance)
                continue
            ref = states.get(kind.ref)
            if ref is None:
                results.append(False)
                continue
            d = relative_distance(trig, ref, kind.distance_type, kind.freespace)
            if isinstance(kind, m.TimeHeadwayCondition):
                d = d / trig.speed if trig.speed > 1e-9 else math.inf
            results.append(compare(d, kind.rule, kind.value))
        return all(results) if kind.rule_all else any(results)


# ----------------------------------------------------------------------------- actions

@dataclass
class _ActionRun:
    """One action on one actor. ``domain``: "longitudinal" or "lateral" (a new action of a domain ends
    the actor's running one)."""

    action: m.Action
    actor: str
    domain: str
    t0: float = 0.0
    duration: float = 0.0
    start_value: float = 0.0    # speed: v0; lateral: the distance to move
    target: float = 0.0         # speed: v1
    moved: float = 0.0          # lateral: how far it has moved so far
    last_command: float = 0.0
    reached: bool = False
    done: bool = False


class StoryRunner:
    """Runs one :class:`~sim.openscenario.model.OpenScenario` against a :class:`World`."""

    def __init__(self, scenario: m.OpenScenario, tick_s: float, world: World) -> None:
        self.sc = scenario
        self.tick_ns = round(tick_s * 1e9)
        self.tick_s = self.tick_ns / 1e9
        self.world = world
        self.conditions = _Conditions(self)
        self.conditions.add(scenario.stop)
        for story in scenario.stories:
            for act in story.acts:
                self.conditions.add(act.start)
                self.conditions.add(act.stop)
                for grp in act.groups:
                    for man in grp.maneuvers:
                        for ev in man.events:
                            self.conditions.add(ev.start)
        self.act_state: dict[int, str] = {}     # standby, running, complete
        self.event_state: dict[int, str] = {}
        self.event_runs: dict[int, list[_ActionRun]] = {}
        self.running: dict[tuple[str, str], _ActionRun] = {}  # (actor, domain) -> run
        self.stopped = False
        self.speed: dict[str, float] = {}       # each scripted entity's held speed
        #: (time_s, element path, "start" | "end") of every act and event, in order (tests and docs read it).
        self.log: list[tuple[float, str, str]] = []

    def time_s(self, k: int) -> float:
        return k * self.tick_ns / 1e9

    def start(self, speeds: dict[str, float]) -> None:
        """The scripted entities' speeds at t = 0 (held until an action changes them)."""
        self.speed = dict(speeds)

    def tick(self, k: int, states: dict[str, EntityState]) -> None:
        """Evaluate tick ``k`` on ``states`` (entity name -> state; absent: not in the world any more)
        and command the step to tick k + 1."""
        t = self.time_s(k)
        self.conditions.update(k, states)
        if not self.stopped and self.conditions.fires(self.sc.stop):
            self.stopped = True
            self.log.append((t, "Storyboard", "stop"))
            for run in list(self.running.values()):
                self._end(run)
        if not self.stopped:
            self._advance_storyboard(t, states)
        for run in list(self.running.values()):
            if run.actor not in states:
                self._end(run)
        self._measure(states)
        for run in list(self.running.values()):
            self._command(run, t, states)
        for name, v in self.speed.items():
            if name in states:
                self.world.set_speed(name, v)
        self._close_events(t)

    # --- acts and events

    def _advance_storyboard(self, t: float, states: dict[str, EntityState]) -> None:
        for story in self.sc.stories:
            for act in story.acts:
                key = id(act)
                state = self.act_state.setdefault(key, "standby")
                if state == "standby" and (not act.start.groups or self.conditions.fires(act.start)):
                    self.act_state[key] = state = "running"
                    self.log.append((t, act.path, "start"))
                if state != "running":
                    continue
                if act.stop.groups and self.conditions.fires(act.stop):
                    self.act_state[key] = "complete"
                    self.log.append((t, act.path, "end"))
                    for grp in act.groups:
                        for man in grp.maneuvers:
                            for ev in man.events:
                                self._stop_event(ev, t)
                    continue
                for grp in act.groups:
                    for man in grp.maneuvers:
                        for ev in man.events:
                            self._maybe_start(ev, man, grp, t, states)
                if all(self.event_state.get(id(ev)) == "complete" for grp in act.groups for man in grp.maneuvers
                       for ev in man.events):
                    self.act_state[key] = "complete"
                    self.log.append((t, act.path, "end"))

    def _maybe_start(self, ev: m.Event, man: m.Maneuver, grp: m.ManeuverGroup, t: float,
                     states: dict[str, EntityState]) -> None:
        key = id(ev)
        if self.event_state.setdefault(key, "standby") != "standby":
            return
        if ev.start.groups and not self.conditions.fires(ev.start):
            return
        others = [o for o in man.events if o is not ev and self.event_state.get(id(o)) == "running"]
        if others and ev.priority == "skip":
            return
        if ev.priority in ("overwrite", "override"):
            for other in others:
                self._stop_event(other, t)
        self.event_state[key] = "running"
        self.log.append((t, ev.path, "start"))
        runs = self.event_runs[key] = []
        for action in ev.actions:
            for actor in grp.actors:
                if actor not in states:
                    continue
                run = _ActionRun(action, actor, "longitudinal" if isinstance(action, m.SpeedAction) else "lateral")
                old = self.running.get((actor, run.domain))
                if old is not None:
                    self._end(old)
                self._begin(run, t, states)
                self.running[(actor, run.domain)] = run
                runs.append(run)

    def _stop_event(self, ev: m.Event, t: float) -> None:
        if self.event_state.get(id(ev)) == "running":
            for run in self.event_runs.get(id(ev), []):
                self._end(run)
            self.event_state[id(ev)] = "complete"
            self.log.append((t, ev.path, "end"))
        elif self.event_state.get(id(ev), "standby") == "standby":
            self.event_state[id(ev)] = "complete"

    def _close_events(self, t: float) -> None:
        for key, runs in self.event_runs.items():
            if self.event_state.get(key) == "running" and all(r.done for r in runs):
                self.event_state[key] = "complete"
                ev = next(e for s in self.sc.stories for a in s.acts for g in a.groups for mn in g.maneuvers
                          for e in mn.events if id(e) == key)
                self.log.append((t, ev.path, "end"))

    def _end(self, run: _ActionRun) -> None:
        run.done = True
        if self.running.get((run.actor, run.domain)) is run:
            del self.running[(run.actor, run.domain)]

    # --- one action

    def _fail(self, action: m.Action, reason: str) -> ScriptError:
        return ScriptError(" ".join(f"{self.sc.file}: {action.path}: {reason}".split()))

    def _begin(self, run: _ActionRun, t: float, states: dict[str, EntityState]) -> None:
        a, me = run.action, states[run.actor]
        run.t0 = t
        if isinstance(a, m.SpeedAction):
            v0 = self.speed.get(run.actor, me.speed)
            run.start_value, run.target = v0, self._speed_target(a, states, v0)
            run.duration = self._speed_duration(a, v0, run.target)
            return
        if isinstance(a, m.LaneChangeAction):
            distance = self.world.lane_change_distance(run.actor, a, a.ref)
            if a.dynamics.dimension == "time":
                duration = a.dynamics.value
            else:
                if me.speed <= 0.1:
                    raise self._fail(a, f"a lane change over {a.dynamics.value} m needs the entity moving; "
                                     f"{run.actor} is at {me.speed:.2f} m/s")
                duration = a.dynamics.value / me.speed
            shape_name = a.dynamics.shape
        else:
            assert isinstance(a, m.LaneOffsetAction)
            target = a.value * self.world.t_sign(run.actor)
            if a.ref is not None:
                target += self.world.lane_offset(a.ref) if a.ref in states else 0.0
            distance = target - self.world.lane_offset(run.actor)
            coeff = _PEAK_ACCEL[a.shape]
            assert coeff is not None
            duration = math.sqrt(coeff * abs(distance) / a.max_lateral_acc)
            shape_name = a.shape
        self._check_lateral(a, shape_name, distance, duration)
        run.start_value, run.duration = distance, duration

    def _check_lateral(self, a: m.Action, shape_name: str, distance: float, duration: float) -> None:
        if abs(distance) < 1e-6:
            return
        if duration <= 0:
            raise self._fail(a, "a lateral move needs a duration > 0")
        speed = _PEAK_SPEED[shape_name] * abs(distance) / duration
        coeff = _PEAK_ACCEL[shape_name]
        accel = abs(distance) / duration / self.tick_s if coeff is None else coeff * abs(distance) / duration ** 2
        if speed > MAX_SPEED_LAT_MPS + 1e-9 or accel > MAX_ACCEL_LAT_MPS2 + 1e-9:
            raise self._fail(a, f"moving {abs(distance):.2f} m sideways in {duration:.2f} s ({shape_name}) needs "
                             f"{speed:.2f} m/s and {accel:.2f} m/s^2; scripted entities move sideways at up to "
                             f"{MAX_SPEED_LAT_MPS} m/s and {MAX_ACCEL_LAT_MPS2} m/s^2 (the sublane model's limits)")

    def _speed_target(self, a: m.SpeedAction, states: dict[str, EntityState], v0: float) -> float:
        if a.ref is None:
            target = a.value
        else:
            ref = states.get(a.ref)
            ref_speed = ref.speed if ref is not None else v0
            target = ref_speed + a.value if a.relative == "delta" else ref_speed * a.value
        target = max(target, 0.0)  # no reversing: a target below 0 stops the entity
        if target > MAX_SPEED_MPS:
            raise self._fail(a, f"target speed {target:.2f} m/s is above the {MAX_SPEED_MPS} m/s rvd scripts")
        return target

    def _speed_duration(self, a: m.SpeedAction, v0: float, v1: float) -> float:
        dyn = a.dynamics
        if dyn.shape == "step":
            return 0.0
        if dyn.dimension == "time":
            return dyn.value
        if dyn.dimension == "rate":
            return abs(v1 - v0) / dyn.value
        return 2.0 * dyn.value / (v0 + v1) if v0 + v1 > 0 else 0.0

    def _measure(self, states: dict[str, EntityState]) -> None:
        """Count how far each lateral action's actor moved over the step just made."""
        for run in self.running.values():
            if run.domain == "lateral" and run.last_command != 0.0:
                moved = self.world.moved_sideways(run.actor)
                run.moved += run.last_command if moved is None else moved
                run.last_command = 0.0

    def _command(self, run: _ActionRun, t: float, states: dict[str, EntityState]) -> None:
        a = run.action
        tau = 1.0 if run.duration <= 0 else (t + self.tick_s - run.t0) / run.duration
        if isinstance(a, m.SpeedAction):
            if run.reached:  # a continuous relative target follows its reference
                run.target = self._speed_target(a, states, self.speed[run.actor])
                self.speed[run.actor] = run.target
                return
            f = shape(a.dynamics.shape, tau)
            self.speed[run.actor] = run.start_value + (run.target - run.start_value) * f
            if tau >= 1.0 - 1e-9:
                self.speed[run.actor] = run.target
                run.reached = True
                if not a.continuous:
                    self._end(run)
            return
        shape_name = a.dynamics.shape if isinstance(a, m.LaneChangeAction) else a.shape
        want = run.start_value * shape(shape_name, tau)
        step = want - run.moved
        if abs(step) > 1e-9:
            self.world.move_sideways(run.actor, step)
            run.last_command = step
        if tau >= 1.0 - 1e-9:
            run.reached = True
            if not (isinstance(a, m.LaneOffsetAction) and a.continuous):
                self._end(run)
