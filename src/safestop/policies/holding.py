"""The holding strategies transit engineers run: no control, three headway rules and schedule holding.

All of them run in the plant's *headway* operating mode (``operations.mode = "headway"``): at a street
stop a dwelling bus may leave once its riders are off and either nobody waits or it has dwelled its
scheduled dwell, and must leave after scheduled dwell + ``max_hold_s``; the depot dispatches by the
timetable whatever the mode. Between stops every bus cruises at one speed level (``cruise_level``,
by default u = 1: "drive with the traffic"), as the feasible levels allow.

A bus is *ready* at a stop at the first second its riders are off and nobody waits (or it is
full). At a control stop a holding rule computes the hold ``D`` once, at that second ``r``; the bus
then leaves at the first second ``t >= r + D`` at which it is ready again (riders who arrived
during the hold are boarded, never left behind by the rule). Elsewhere it leaves when ready.

- ``no-control``: never holds.
- ``forward-headway`` (Daganzo 2009): ``D = max(0, slack_s + gain * (H - h_f))``, ``h_f`` the
  forward headway between the same event of the bus ahead and this bus at the stop: their arrivals
  (``measure_at = "arrival"``, the paper's) or their first ready seconds (``"ready"``, the EXACT
  testbed's). It never contains the leader's hold, so ``E[h_f] = H`` and the mean hold is the slack.
- ``two-way`` (backward-forward, after Daganzo & Pilachowski 2011):
  ``D = max(0, slack_s + gain * (h_b - h_f))``, ``h_b`` the backward headway: the predicted arrival
  of the following bus at this stop minus this bus's arrival. ``gain = 0.5`` splits the difference.
- ``self-coordinating`` (Bartholdi & Eisenstein 2012): ``D = gain * max(0, h_b)``, ``h_b`` from
  ``r`` to the follower's predicted arrival; no target.
- ``schedule-holding`` (Xuan, Argote & Daganzo 2011, "simple control"): on a virtual schedule (the
  timetable plus the slack at every control stop upstream), ``D = max(0, slack_s + gain * e_a -
  e_r)`` with ``e_a``, ``e_r`` the lateness at arrival and at ``r``: the bus leaves at the virtual
  departure plus the share ``gain`` of its arrival lateness.

Buses are taken in arrival order, so two buses ready in the same second get different holds.

See ``docs/strategies.md`` for the sources and the parameters.
"""

from __future__ import annotations

import operator
from abc import abstractmethod
from dataclasses import dataclass
from typing import Any, Literal, SupportsIndex

from safestop.model.plant import DWELL, GARAGE, MOVE, BusState, PlantModel, PlantState
from safestop.model.scenario import Scenario
from safestop.model.startup import virtual_bus_s
from safestop.policies.base import OperatingMode, Policy
from safestop.policies.params import PolicyParams, param, policy_error

__all__ = [
    "ForwardHeadwayPolicy",
    "HoldingPolicy",
    "NoControlPolicy",
    "OperatingMode",
    "ScheduleHoldingPolicy",
    "SelfCoordinatingPolicy",
    "TwoWayPolicy",
    "is_ready",
    "predicted_arrival_s",
    "scenario_for",
]

def scenario_for(scenario: Scenario, policy: Policy) -> Scenario:
    """``scenario`` as ``policy`` runs it (:meth:`Policy.adapt_scenario`: in the mode it needs)."""
    return policy.adapt_scenario(scenario)


def is_ready(model: PlantModel, state: PlantState, bus: BusState) -> bool:
    """Dwelling with every rider off and nobody waiting (or full): nothing keeps it at the stop."""
    if bus.mode != DWELL or bus.to_alight > 0:
        return False
    return bus.door_closed or state.queues[bus.stop] == 0 or bus.onboard >= model.capacity


def _segment_m(model: PlantModel, stop: int) -> float:
    """Length of the segment from ``stop`` to the next stop (the last one ends at the depot)."""
    nxt = model.theta[stop + 1] if stop + 1 < model.n_stops else model.loop_m
    return nxt - model.theta[stop]


def _leave_estimate(model: PlantModel, bus: int, ordinal: int, stop: int, arrived_s: float) -> float | None:
    """When a bus that reached ``stop`` at ``arrived_s`` is expected to leave it (None: no trip left)."""
    sched = model.timetable.scheduled(bus, ordinal, stop)
    if sched is None:
        return None
    arr, dep = sched
    if stop == 0:  # the depot dispatches by the timetable, never before the full layover
        return float(max(dep, arrived_s + (dep - arr)))
    return arrived_s + (dep - arr)


def predicted_arrival_s(
    model: PlantModel, state: PlantState, bus: BusState, stop: int, cruise_u: float
) -> float | None:
    """Predict when ``bus`` reaches ``stop`` next: its arrival time if it dwells there now.

    The prediction is what a dispatcher with the buses' positions would make: the remaining
    distance at the bus's cruise speed (``cruise_u`` times its metres a second at level 1: its
    ``traffic_mps`` on the segment it is on, ``c_s * f[h]`` on the ones after where the scenario
    gives per-segment speeds), the scheduled dwell at every stop on the way, and at the depot the
    timetable's dispatch. None if the bus has no trip left that reaches ``stop``.
    """
    t = float(state.t_s)
    if bus.mode == GARAGE:
        sched = model.timetable.scheduled(bus.index, 0, stop)
        return None if sched is None else float(sched[0])
    if model.schedule_of(bus) is None:
        return None  # parked after its last trip
    speed = max(cruise_u * bus.traffic_mps, 1e-9)  # on the segment the bus is on
    ordinal, m = bus.ordinal, bus.stop
    if bus.mode == DWELL:
        if m == stop:
            return float(bus.arrival_s)
        clock = _leave_estimate(model, bus.index, ordinal, m, float(bus.arrival_s))
        if clock is None:
            return None
        clock = max(clock, t)
    else:
        clock = t + max(model.zone_start(bus) - bus.position_m, 0.0) / speed
        if m == 0:
            ordinal += 1
        if m == stop:
            return clock if model.timetable.scheduled(bus.index, ordinal, stop) is not None else None
        clock = _leave_estimate(model, bus.index, ordinal, m, clock)
    for _ in range(model.n_stops):
        if clock is None:
            return None
        clock += _segment_m(model, m) / max(cruise_u * model.segment_mps(bus, m), 1e-9)
        m = (m + 1) % model.n_stops
        if m == 0:
            ordinal += 1
        if model.timetable.scheduled(bus.index, ordinal, m) is None:
            return None
        if m == stop:
            return clock
        clock = _leave_estimate(model, bus.index, ordinal, m, clock)
    return None  # not reached: one loop passes every stop


class NoControlPolicy(Policy):
    """No control: cruise at the nominal level, leave each stop as soon as boarding is done."""

    name = "no-control"

    @dataclass(frozen=True)
    class Params(PolicyParams):
        """The parameters this policy declares (its help is in `safestop policies`)."""

        cruise_level: float = param(1.0, "speed level between stops, a multiple of speed.level_step "
                                    "(1: drive with the traffic)", low=0.0, low_open=True)

    params: Params

    def __init__(self, params: PolicyParams | None = None, /, **values: Any) -> None:
        super().__init__(params, **values)
        self._cruise_index = 0

    @property
    def cruise_level(self) -> float:
        """The speed level buses cruise at between stops."""
        return self.params.cruise_level

    @property
    def operating_mode(self) -> OperatingMode:
        """Headway mode: the policy releases buses from street stops itself."""
        return "headway"

    def reset(self, model: PlantModel) -> None:
        super().reset(model)  # the operating mode first
        steps = self.cruise_level / model.lam
        if abs(steps - round(steps)) > 1e-9 or not 1 <= round(steps) <= model.n_levels:
            raise self.param_error(
                f"must be a speed level from {model.lam:g} to {model.n_levels * model.lam:g} in steps of "
                f"{model.lam:g}, got {self.cruise_level:g}", "cruise_level")
        self._cruise_index = round(steps)

    def decide(self, state: PlantState) -> list[int]:
        model = self.model
        out: list[int] = []
        for bus in state.buses:
            options = model.feasible_levels(state, bus)
            if len(options) == 1:
                out.append(options[0])
            elif bus.mode == MOVE:
                out.append(min(options, key=lambda i: (abs(i - self._cruise_index), i)))
            else:
                out.append(1 if self._release(state, bus) else 0)
        return out

    def _release(self, state: PlantState, bus: BusState) -> bool:
        """Whether a dwelling bus the rules let go should go now."""
        return is_ready(self.model, state, bus)

    def describe(self) -> dict[str, object]:
        return {"name": self.name, "operating_mode": self.operating_mode, "cruise_level": self.cruise_level}


class HoldingPolicy(NoControlPolicy):
    """A holding rule at control stops: the hold is computed once, when the bus is first ready there.

    Subclasses define :meth:`hold_s`. ``control_stops`` is ``"auto"`` (the default: the scenario's
    control points, ``operations.control_stops``, else every street stop), ``"all"`` (every street
    stop), a list of stop indices, or indices joined by ``+`` (``"1+3"``), as the command line writes
    them. A rule with a slack takes the scenario's ``operations.control_slack_s`` when ``slack_s`` is
    not given (else its default).
    ``measure_at`` is the event the forward headway is measured between: ``"arrival"`` (the second
    each bus arrived at the stop) or ``"ready"`` (the second each was first ready to leave it).
    ``only_between_buses`` holds only a bus with a bus in service ahead of it and one behind it (the
    buses of the trips before and after its own in the timetable), as the EXACT testbed does; the
    others leave when ready.

    The forward headway's corner cases (see :meth:`forward_headway_s`): the first bus at a stop
    measures from the virtual bus of the scenario's start (``startup.arrivals =
    "after_virtual_bus"``, the testbed's bus 0), or takes the target headway without one; a bus
    whose leader has since left the route still measures from the leader's event there; of buses
    whose events fall in the same second, each measures from the one before it, moved by the part of
    that bus's hold the group's first bus did not get, so a group of any size leaves spaced.
    """

    @dataclass(frozen=True)
    class Params(NoControlPolicy.Params):
        """The parameters this policy declares (its help is in `safestop policies`)."""

        control_stops: str | int | tuple[int, ...] = param(
            "auto", "the stops that hold: 'auto' (the scenario's control points, else every street stop), "
            "'all' (every street stop) or stop numbers joined by '+'",
            kind="'auto', 'all' or stop numbers joined by '+'")
        only_between_buses: bool = param(False, "hold only a bus with a bus ahead and one behind on the route "
                                         "(the EXACT testbed's reading)")
        board_during_hold: bool = param(True, "a held bus boards riders who come during the hold (false: its "
                                        "door closes when it is first ready, the testbed's holder)")

    params: Params

    def __init__(self, params: PolicyParams | None = None, /, **values: Any) -> None:
        super().__init__(params, **values)
        self.only_between_buses = bool(self.params.only_between_buses)
        self.board_during_hold = bool(self.params.board_during_hold)
        self._control_spec: object = self.params.control_stops
        self.control_stops: tuple[int, ...] = ()
        self.holds: list[tuple[int, int, int, float]] = []  # (bus, stop, ready_s, hold_s), for inspection
        self._seen: dict[int, tuple[int, int, int]] = {}
        # per stop, the last event there (its second and bus); per bus, its leader's at its stop
        self._last_arrival: dict[int, tuple[int, int]] = {}
        self._leader_arrival: dict[int, tuple[int, int] | None] = {}
        self._last_ready: dict[int, tuple[int, int]] = {}
        # per stop and bus: its last measured event second there, its release second and that of the
        # first bus of its same-second group
        self._released: dict[int, dict[int, tuple[int, float, float]]] = {}
        self._visit: dict[int, tuple[int, int, int]] = {}
        self._release_at: dict[int, float] = {}
        self._virtual: tuple[list[float], list[float]] | None = None

    default_slack_s = 0.0
    """The slack of a rule that has one, when neither the policy nor the scenario gives one."""

    @property
    def measure_at(self) -> str:
        """The event forward headways are measured between (``arrival`` unless the rule declares it)."""
        return str(getattr(self.params, "measure_at", "arrival"))

    def expected_hold_s(self) -> float:
        """The mean hold the rule gives a bus at a control stop in steady state (its virtual bus holds it)."""
        return 0.0

    def _set_slack(self, given: float | None) -> None:
        """The slack of a rule that declares one: the value given, else (until :meth:`resolve_slack`) the default."""
        self._slack_given = given
        self.slack_s = self.default_slack_s if given is None else float(given)

    def resolve_slack(self, scenario: Scenario) -> None:
        """Take the scenario's ``operations.control_slack_s`` as the slack if the policy was given none."""
        if getattr(self, "_slack_given", 0.0) is None:
            given = scenario.operations.control_slack_s
            self.slack_s = self.default_slack_s if given is None else float(given)

    def adapt_scenario(self, scenario: Scenario) -> Scenario:
        """The scenario in headway mode; with a virtual-bus start its virtual bus holds as this rule's buses.

        The virtual bus of ``startup.arrivals = "after_virtual_bus"`` holds :meth:`expected_hold_s` at
        this policy's control stops (``startup.virtual_hold_s`` and ``virtual_hold_stops``), so the
        riders' start and the first bus's forward headway follow from the policy on every command. A
        scenario that sets ``virtual_hold_s`` itself (above 0) keeps it.
        """
        adapted = super().adapt_scenario(scenario)
        self.resolve_slack(adapted)
        if not self.board_during_hold and not adapted.operations.close_doors_when_ready:
            data = adapted.model_dump()
            data["operations"]["close_doors_when_ready"] = True
            adapted = Scenario.from_dict(data, source=adapted.name)
        su = adapted.startup
        hold = self.expected_hold_s()
        if su.arrivals != "after_virtual_bus" or su.virtual_hold_s > 0 or hold <= 0:
            return adapted
        stops = _parse_stops(self.name, self._control_spec, adapted.n_stops, adapted.operations.control_stops)
        data = adapted.model_dump()
        data["startup"]["virtual_hold_s"] = hold
        data["startup"]["virtual_hold_stops"] = None if len(stops) == adapted.n_stops - 1 else list(stops)
        return Scenario.from_dict(data, source=adapted.name)

    def reset(self, model: PlantModel) -> None:
        super().reset(model)
        self.control_stops = _parse_stops(self.name, self._control_spec, model.n_stops,
                                          model.scenario.operations.control_stops)
        self.resolve_slack(model.scenario)
        self.holds = []
        self._seen = {}
        self._last_arrival = {}
        self._leader_arrival = {}
        self._last_ready = {}
        self._released = {}
        self._visit = {}
        self._release_at = {}
        self._virtual = virtual_bus_s(model.scenario, model.timetable)

    def target_headway_s(self) -> float:
        """Return the headway the rule aims at: the scenario's scheduled headway unless overridden."""
        return float(self.model.scenario.headway)

    @abstractmethod
    def hold_s(self, state: PlantState, bus: BusState, forward_s: float | None) -> float:
        """Return the hold of ``bus``, first ready at its stop at ``state.t_s``.

        ``forward_s`` is the forward headway between the same event (``measure_at``) of the bus
        ahead at this stop and of this bus (:meth:`forward_headway_s`), None when there is no bus
        ahead to measure from (no bus before at the stop and no virtual bus).
        """

    def forward_headway_s(self, stop: int, event_s: float, leader: tuple[int, int] | None) -> float | None:
        """The forward headway of a bus whose event at ``stop`` is ``event_s``; ``leader``: the event before it.

        ``leader`` is (second, bus) of the previous event of the same kind at the stop, None for the
        first bus there, which measures from the virtual bus (None without one). A leader whose event
        is in the same second counts from its event moved by its own hold minus the hold of the first
        bus of that second (both known once decided): two buses tied get 0 s and the second is held
        ``gain * H`` more; a third one is held more again, by the second's extra hold.
        """
        if leader is None:
            if self._virtual is None:
                return None
            virtual = self._virtual[0 if self.measure_at == "arrival" else 1][stop]
            return float(event_s - virtual)
        lead_s, lead_bus = leader
        reference = float(lead_s)
        if lead_s == event_s:
            released = self._released.get(stop, {}).get(lead_bus)
            if released is not None and released[0] == lead_s:  # decided at this visit
                reference += released[1] - released[2]
        return float(event_s) - reference

    def has_neighbours(self, state: PlantState, bus: BusState) -> bool:
        """Whether the buses of the trips just before and after this bus's trip are in service."""
        tt = self.model.timetable
        trip = tt.trip_of(bus.index, bus.ordinal)
        if trip is None or trip == 0 or trip + 1 >= tt.n_trips:
            return False
        for other in (int(tt.trip_bus[trip - 1]), int(tt.trip_bus[trip + 1])):
            b = state.buses[other]
            if b.mode == GARAGE or self.model.schedule_of(b) is None:
                return False
        return True

    def decide(self, state: PlantState) -> list[int]:
        model = self.model
        t = state.t_s
        # Buses in the order they arrived (then by index): of buses that arrived or became ready in
        # the same second, each measures from the one before it (forward_headway_s), so they never
        # get equal holds and leave together.
        dwelling = sorted((b for b in state.buses if b.mode == DWELL), key=lambda b: (b.arrival_s, b.index))
        for bus in dwelling:
            visit = (bus.ordinal, bus.stop, bus.arrival_s)
            if self._seen.get(bus.index) != visit:
                self._seen[bus.index] = visit
                self._leader_arrival[bus.index] = self._last_arrival.get(bus.stop)
                self._last_arrival[bus.stop] = (bus.arrival_s, bus.index)
        for bus in dwelling:
            if bus.stop not in self.control_stops:
                continue
            visit = (bus.ordinal, bus.stop, bus.arrival_s)
            if self._visit.get(bus.index) == visit or not is_ready(model, state, bus):
                continue
            self._visit[bus.index] = visit
            leader_ready = self._last_ready.get(bus.stop)
            self._last_ready[bus.stop] = (t, bus.index)
            if self.measure_at == "arrival":
                leader = self._leader_arrival.get(bus.index)
                event = bus.arrival_s
            else:
                leader, event = leader_ready, t
            self._release_at[bus.index] = t + self.decide_hold(state, bus, event, leader)
        return super().decide(state)

    def decide_hold(self, state: PlantState, bus: BusState, event_s: int, leader: tuple[int, int] | None) -> float:
        """Decide and record the hold of ``bus``, first ready at its control stop at ``state.t_s``.

        ``event_s`` is the bus's event there (``measure_at``) and ``leader`` the (second, bus) of the
        event before it at the stop, None for the first bus there (:meth:`forward_headway_s`). The
        hold is recorded for the same-second rule of the buses after it, so a caller that decides
        holds itself (the holding env's rule agent) gets the rule's holds by calling this.
        """
        t = state.t_s
        hold = self.hold_s(state, bus, self.forward_headway_s(bus.stop, event_s, leader))
        if self.only_between_buses and not self.has_neighbours(state, bus):
            hold = 0.0
        self.holds.append((bus.index, bus.stop, t, hold))
        released = self._released.setdefault(bus.stop, {})
        first = t + hold
        if leader is not None and leader[0] == event_s:
            lead = released.get(leader[1])
            if lead is not None and lead[0] == event_s:
                first = lead[2]
        released[bus.index] = (event_s, t + hold, first)
        return hold

    def _release(self, state: PlantState, bus: BusState) -> bool:
        if not is_ready(self.model, state, bus):
            return False
        if bus.stop not in self.control_stops:
            return True
        # decide() has recorded this visit's release time: the bus is ready at a control stop
        return state.t_s >= self._release_at[bus.index] - 1e-9

    def backward_headway_s(self, state: PlantState, bus: BusState, since_s: float | None = None) -> float:
        """Predicted arrival of the following bus at this stop minus ``since_s`` (default now); the target if alone."""
        t = float(state.t_s) if since_s is None else since_s
        best: float | None = None
        for other in state.buses:
            if other.index == bus.index:
                continue
            if other.mode == DWELL and other.stop == bus.stop and (other.arrival_s, other.index) < (
                    bus.arrival_s, bus.index):
                continue  # arrived before this bus: it is ahead, not behind
            eta = predicted_arrival_s(self.model, state, other, bus.stop, self.cruise_level)
            if eta is not None and (best is None or eta < best):
                best = eta
        return self.target_headway_s() if best is None else best - t

    def describe(self) -> dict[str, object]:
        out: dict[str, object] = {**super().describe(), "control_stops": self._describe_stops()}
        if self.only_between_buses:
            out["only_between_buses"] = True
        if not self.board_during_hold:
            out["board_during_hold"] = False
        return out

    def _describe_stops(self) -> object:
        spec = self.params.control_stops
        if isinstance(spec, str | int):
            return spec
        return list(spec)


def _slack_param(default_s: float, what: str = "seconds added to every hold") -> float | None:
    """A rule's ``slack_s``: unset, the scenario's control slack, else ``default_s`` (its ``default_slack_s``)."""
    return param(None, f"{what} (default: the scenario's control slack, else {default_s:g} s)", low=0.0, unit="s")


_HEADWAY_EVENT = "the event forward headways are measured between: the arrivals or the first ready seconds"


class _SlackRule(HoldingPolicy):
    """A holding rule of a gain and a slack (forward-headway, two-way, schedule-holding).

    Each rule declares its own ``gain`` and ``slack_s`` (their defaults and help differ), in this
    order after :class:`HoldingPolicy`'s parameters; this class reads them.
    """

    @dataclass(frozen=True)
    class Params(HoldingPolicy.Params):
        """The parameters every rule of a gain and a slack declares."""

        gain: float = param(0.5, "share of the rule's error the hold makes up", low=0.0, high=1.0)
        slack_s: float | None = _slack_param(HoldingPolicy.default_slack_s)

    params: Params

    def __init__(self, params: PolicyParams | None = None, /, **values: Any) -> None:
        super().__init__(params, **values)
        self.gain = float(self.params.gain)
        self._set_slack(self.params.slack_s)


class ForwardHeadwayPolicy(_SlackRule):
    """Forward-headway holding (Daganzo 2009): hold max(0, slack + gain (H - forward headway))."""

    name = "forward-headway"
    default_slack_s = 20.0

    @dataclass(frozen=True)
    class Params(_SlackRule.Params):
        """The parameters this policy declares (its help is in `safestop policies`)."""

        gain: float = param(0.5, "share of the headway error the hold makes up", low=0.0, high=1.0)
        slack_s: float | None = _slack_param(20.0)
        target_headway_s: float | None = param(None, "the headway aimed at (default: the scenario's)", low=0.0,
                                               low_open=True, unit="s")
        measure_at: Literal["arrival", "ready"] = param("arrival", _HEADWAY_EVENT)

    params: Params

    def __init__(self, params: PolicyParams | None = None, /, **values: Any) -> None:
        super().__init__(params, **values)
        self.target = self.params.target_headway_s

    def target_headway_s(self) -> float:
        return self.target if self.target is not None else super().target_headway_s()

    def expected_hold_s(self) -> float:
        """The slack: the forward headway's mean is the target, so the mean hold is the slack."""
        return self.slack_s

    def hold_s(self, state: PlantState, bus: BusState, forward_s: float | None) -> float:
        target = self.target_headway_s()
        forward = target if forward_s is None else forward_s
        return max(0.0, self.slack_s + self.gain * (target - forward))

    def describe(self) -> dict[str, object]:
        return {**super().describe(), "gain": self.gain, "slack_s": self.slack_s, "measure_at": self.measure_at,
                "target_headway_s": self.target_headway_s() if self._model is not None else self.target}


class TwoWayPolicy(_SlackRule):
    """Two-way holding (backward-forward): hold max(0, slack + gain (backward - forward headway))."""

    name = "two-way"
    default_slack_s = 10.0

    @dataclass(frozen=True)
    class Params(_SlackRule.Params):
        """The parameters this policy declares (its help is in `safestop policies`)."""

        gain: float = param(0.5, "share of the backward minus the forward headway held (0.5 splits it)",
                            low=0.0, high=1.0)
        slack_s: float | None = _slack_param(10.0)
        measure_at: Literal["arrival", "ready"] = param("arrival", _HEADWAY_EVENT)

    params: Params

    def expected_hold_s(self) -> float:
        """The slack: the backward and forward headways have equal means."""
        return self.slack_s

    def hold_s(self, state: PlantState, bus: BusState, forward_s: float | None) -> float:
        # Both gaps between arrivals at this stop: the follower's predicted one minus this bus's,
        # and this bus's minus the leader's (or the leader's and this bus's ready seconds).
        backward = self.backward_headway_s(state, bus, since_s=float(bus.arrival_s))
        forward = self.target_headway_s() if forward_s is None else forward_s
        return max(0.0, self.slack_s + self.gain * (backward - forward))

    def describe(self) -> dict[str, object]:
        return {**super().describe(), "gain": self.gain, "slack_s": self.slack_s, "measure_at": self.measure_at}


class SelfCoordinatingPolicy(HoldingPolicy):
    """Self-coordinating buses (Bartholdi & Eisenstein 2012): hold gain times the backward headway."""

    name = "self-coordinating"

    @dataclass(frozen=True)
    class Params(HoldingPolicy.Params):
        """The parameters this policy declares (its help is in `safestop policies`)."""

        gain: float = param(0.3, "share of the backward headway held", low=0.0, high=1.0, high_open=True)

    params: Params

    def __init__(self, params: PolicyParams | None = None, /, **values: Any) -> None:
        super().__init__(params, **values)
        self.gain = float(self.params.gain)

    def hold_s(self, state: PlantState, bus: BusState, forward_s: float | None) -> float:
        return self.gain * max(0.0, self.backward_headway_s(state, bus))

    def describe(self) -> dict[str, object]:
        return {**super().describe(), "gain": self.gain}


class ScheduleHoldingPolicy(_SlackRule):
    """Schedule-based "simple control" (Xuan, Argote & Daganzo 2011): keep a share of the lateness.

    ``measure_at = "ready"`` (the default) holds ``max(0, slack + gain e_a - e_r)`` at the ready
    second, where the dwell is known; ``"arrival"`` is the paper's form at arrival, the dwell
    predicted from the gap to the bus ahead: ``max(0, slack + (gain - 1) e_a + beta (e_a' - e_a))``,
    ``e_a'`` the arrival deviation of the bus before it at the stop (0 for the virtual bus), ``beta``
    the stop's arrival rate over the boarding rate unless given (the EXACT testbed's two forms).
    """

    name = "schedule-holding"
    default_slack_s = 20.0

    @dataclass(frozen=True)
    class Params(_SlackRule.Params):
        """The parameters this policy declares (its help is in `safestop policies`)."""

        gain: float = param(0.2, "share of the arrival lateness kept", low=0.0, high=1.0)
        slack_s: float | None = _slack_param(20.0, "seconds of slack the virtual schedule adds at every control stop")
        measure_at: Literal["ready", "arrival"] = param("ready", "the form of the rule: at the first ready "
                                                        "second, or the paper's at arrival")
        beta: float | None = param(None, "arrival form: the dwell's share of the headway (default: the stop's "
                                   "arrival rate over the boarding rate)", low=0.0)

    params: Params

    def __init__(self, params: PolicyParams | None = None, /, **values: Any) -> None:
        super().__init__(params, **values)
        self.beta = self.params.beta
        self._arrival_dev: dict[int, float] = {}  # per stop: the arrival deviation of the last bus there
        self._leader_dev: dict[int, float] = {}  # per bus: that of the bus before it at its stop
        self._seen_dev: dict[int, tuple[int, int, int]] = {}

    def reset(self, model: PlantModel) -> None:
        super().reset(model)
        self._arrival_dev = {}
        self._leader_dev = {}
        self._seen_dev = {}

    def expected_hold_s(self) -> float:
        """The slack: the virtual schedule adds it at every control stop."""
        return self.slack_s

    def virtual_schedule(self, bus: BusState) -> tuple[float, float] | None:
        """(arrival, ready) of the virtual schedule at the bus's stop: the timetable plus the slack upstream.

        The virtual bus follows the timetable's runs and dwells and holds ``slack_s`` at every
        control stop, so at stop ``s`` it is ``slack_s`` times the control stops before ``s`` of the
        trip later than the timetable; it is ready ``d_s`` (the scheduled dwell) after it arrives.
        """
        sched = self.model.schedule_of(bus)
        if sched is None:
            return None
        arr, dep = sched
        upstream = sum(1 for c in self.control_stops if c < bus.stop)
        shift = self.slack_s * upstream
        return arr + shift, dep + shift

    def decide(self, state: PlantState) -> list[int]:
        if self.measure_at == "arrival":
            for bus in sorted((b for b in state.buses if b.mode == DWELL), key=lambda b: (b.arrival_s, b.index)):
                visit = (bus.ordinal, bus.stop, bus.arrival_s)
                if self._seen_dev.get(bus.index) == visit:
                    continue
                self._seen_dev[bus.index] = visit
                self._leader_dev[bus.index] = self._arrival_dev.get(bus.stop, 0.0)
                self._arrival_dev[bus.stop] = self.arrival_lateness_s(bus)
        return super().decide(state)

    def arrival_lateness_s(self, bus: BusState) -> float:
        """``e_a``: the bus's arrival at its stop minus the virtual schedule's (0 without a schedule)."""
        virtual = self.virtual_schedule(bus)
        return 0.0 if virtual is None else bus.arrival_s - virtual[0]

    def note_leader(self, bus: BusState, leader: BusState | None) -> None:
        """Record the arrival lateness of the bus before ``bus`` at its stop, for a caller that decides holds itself.

        The arrival form weighs the leader's lateness at its arrival; :meth:`decide` records it every
        second, and the holding env's rule agent, which sees only decisions, passes the leader as it
        arrived (its state then, ``None`` for the first bus at the stop: lateness 0).
        """
        self._leader_dev[bus.index] = 0.0 if leader is None else self.arrival_lateness_s(leader)

    def beta_at(self, stop: int, t_s: int) -> float:
        """``beta``: the given one, or the stop's mean arrival rate over the boarding door's mean rate."""
        if self.beta is not None:
            return self.beta
        model = self.model
        batch_s = t_s - t_s % model.period
        rate = model.batch_distribution(stop, batch_s).mean / model.period
        return rate / model.board_rate

    def hold_s(self, state: PlantState, bus: BusState, forward_s: float | None) -> float:
        virtual = self.virtual_schedule(bus)
        if virtual is None:
            return 0.0
        arrival_dev = bus.arrival_s - virtual[0]  # epsilon: lateness at arrival
        if self.measure_at == "arrival":
            leader_dev = self._leader_dev.get(bus.index, 0.0)
            beta = self.beta_at(bus.stop, state.t_s)
            return max(0.0, self.slack_s + (self.gain - 1.0) * arrival_dev + beta * (leader_dev - arrival_dev))
        ready_dev = state.t_s - virtual[1]  # lateness at the ready second
        # leave at the virtual departure (ready + slack) plus the share `gain` of the arrival lateness
        return max(0.0, self.slack_s + self.gain * arrival_dev - ready_dev)

    def describe(self) -> dict[str, object]:
        out: dict[str, object] = {**super().describe(), "gain": self.gain, "slack_s": self.slack_s,
                                  "measure_at": self.measure_at}
        if self.measure_at == "arrival":
            out["beta"] = self.beta
        return out


def _parse_stops(policy: str, spec: object, n_stops: int, scenario_stops: list[int] | None = None) -> tuple[int, ...]:
    """Control stops from ``"auto"``, ``"all"``, ``"1+3"``, an int or a list of ints; street stops only.

    ``"auto"`` is the scenario's control points (``operations.control_stops``), else every street stop.
    """
    if spec == "auto":
        if scenario_stops is None:
            return tuple(range(1, n_stops))
        spec = list(scenario_stops)
    if spec == "all":
        return tuple(range(1, n_stops))
    if isinstance(spec, str):
        items: list[object] = [p.strip() for p in spec.split("+")]
    elif isinstance(spec, list | tuple):
        items = list(spec)
    else:
        items = [spec]
    stops: list[int] = []
    for item in items:
        try:
            if isinstance(item, bool | float) or not isinstance(item, str | SupportsIndex):
                raise ValueError("not a stop number")
            value = int(item) if isinstance(item, str) else operator.index(item)
        except (TypeError, ValueError):
            raise policy_error(policy, f"must be 'auto', 'all' or stop numbers joined by '+', got {spec!r}",
                               "control_stops") from None
        if not 1 <= value < n_stops:
            raise policy_error(policy, f"must be street stops 1 to {n_stops - 1} (the depot dispatches by the "
                               f"timetable), got {value}", "control_stops")
        if value not in stops:
            stops.append(value)
    return tuple(sorted(stops))
