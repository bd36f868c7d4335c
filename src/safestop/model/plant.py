"""The built-in plant: SPEC.md's rules, one second a step, for every bus and stop.

Each rule is written once, in :mod:`safestop.model.rules`; :func:`advance` applies them to a
:class:`PlantState` in place, in SPEC.md's order within the second. The live simulator calls it
directly; :func:`transition` copies the state first, so a controller can look ahead without touching
the live run. Every rule is checked before anything changes: a level the rules forbid raises
:class:`InfeasibleActionError` and leaves the state as it was.

A bus's *level* is an integer index: speed level ``u = level * lam``, moving ``u * c`` metres a
second. For a dwelling bus, level 1 means "depart now" and 0 "stay". ``c`` is the bus's
``traffic_mps``: its trip's traffic draw, or, where the scenario gives per-segment speeds
(``route.segment_speeds_mps``), ``c_s * f[h]`` of the segment it is on, set as it departs onto it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from safestop.errors import InfeasibleActionError
from safestop.model import rules
from safestop.model.distributions import CountDistribution
from safestop.model.events import Alighted, Arrived, Boarded, Departed, Event, PassengersArrived
from safestop.model.scenario import Scenario
from safestop.model.startup import BatchDistributions
from safestop.model.timetable import Timetable, build_timetable

__all__ = [
    "DWELL",
    "GARAGE",
    "MOVE",
    "BusState",
    "Exogenous",
    "PlantModel",
    "PlantState",
    "advance",
    "initial_state",
    "transition",
]

GARAGE, DWELL, MOVE = 0, 1, 2


class Exogenous(Protocol):
    """The random inputs of the plant, indexed so that draws do not depend on the policy."""

    def arrivals(self, stop: int, t_s: int) -> int: ...
    def alighting(self, bus: int, visit: int, dist: CountDistribution | None = None) -> int: ...
    def traffic(self, bus: int, ordinal: int) -> float: ...
    def destination(self, stop: int, rider: int, dist: CountDistribution) -> int: ...
    def boarding_done(self, bus: int, n: int, elapsed_s: int, dist: CountDistribution) -> bool: ...
    def link_time_factor(self, bus: int, ordinal: int, segment: int) -> float: ...


class BusState:
    """One bus. Mutable, but only :func:`advance` changes it; copy with :meth:`copy`."""

    __slots__ = (
        "alight_credit", "arrival_s", "board_credit", "board_elapsed_s", "boardings", "door_closed", "index",
        "level", "mode",
        "onboard", "onboard_to",
        "ordinal", "position_m", "stop", "to_alight", "traffic_draw_mps", "traffic_mps", "visits",
    )

    def __init__(self, index: int) -> None:
        self.index: int = index
        self.mode: int = GARAGE
        self.ordinal: int = 0  # the bus's own trip count; at the depot, the trip about to start
        self.stop: int = 0  # dwelling: this stop; moving: the next stop to serve
        self.position_m: float = 0.0  # cumulative distance, never decreasing
        self.level: int = 0
        self.arrival_s: int = 0
        self.onboard: int = 0
        self.to_alight: int = 0
        # With an origin-destination table (alighting.od): the riders on board by the stop they
        # alight at, those at the door (to_alight) left out; a tuple, so copy() may share it.
        # Empty without the table.
        self.onboard_to: tuple[int, ...] = ()
        # the boarding door under the rate rule (rules.board_step): its credit, a fraction of a rider
        self.board_credit: float = 0.0
        # the boarding door with boarding times per rider (rules.board_time_step): the elapsed
        # seconds of the boarding in progress, 0 when the door is free
        self.board_elapsed_s: int = 0
        self.boardings: int = 0  # boardings per rider started: index of the next boarding-time draw
        # operations.close_doors_when_ready: the bus was ready at its stop this visit and boards nobody more
        self.door_closed: bool = False
        self.alight_credit: float = 0.0
        self.visits: int = 0  # arrivals at non-depot stops: index of the alighting draw
        # metres a second at level 1 on the segment the bus is on (or last ran): without segment
        # speeds the trip's draw itself; with them c_s * f[h], set when it departs onto a segment
        self.traffic_mps: float = 0.0
        self.traffic_draw_mps: float = 0.0  # the trip's draw of traffic.factor_mps's distribution

    def copy(self) -> BusState:
        """An independent copy."""
        other = BusState.__new__(BusState)
        for name in BusState.__slots__:
            setattr(other, name, getattr(self, name))
        return other

    def key(self) -> tuple[object, ...]:
        """Every field, for equality and hashing in tests and search."""
        return tuple(getattr(self, name) for name in BusState.__slots__)


@dataclass(eq=False)
class PlantState:
    """Time, buses and stop queues at the start of second ``t_s``.

    ``boarders[m]`` counts the riders who have boarded at stop ``m`` so far, every bus together,
    with an origin-destination table (it indexes their destination draws); empty without one.
    """

    t_s: int
    buses: list[BusState]
    queues: list[int]
    boarders: list[int] = field(default_factory=list)

    def copy(self) -> PlantState:
        """An independent copy (the pure transition works on one)."""
        return PlantState(self.t_s, [b.copy() for b in self.buses], list(self.queues), list(self.boarders))

    def key(self) -> tuple[object, ...]:
        """A hashable value equal for equal states."""
        return (self.t_s, tuple(b.key() for b in self.buses), tuple(self.queues), tuple(self.boarders))


class PlantModel:
    """The constants of a scenario in the form the rules use them, and the rules' queries.

    Some attributes keep the paper's symbols (SPEC.md, docs/model.md), so that the rules and the
    controllers that mirror them (``control/``) read as its equations. The public ones, the
    surface the other layers read, and what each holds:

    * ``scenario``, ``timetable``: what the model was made of (the timetable built from the
      scenario unless given); ``n_stops`` (``M + 1``: the depot is stop 0), ``n_buses``.
    * ``theta[m]``: the position of stop ``m`` on the loop (m; stop 0 the depot at 0 m), and
      ``delta`` the half width of a stop's zone (m): a bus is in stop ``m``'s zone when
      ``theta[m] - delta <= P < theta[m] + delta``, ``P`` modulo ``loop_m`` (the loop's length ``L``).
      ``segment_speeds``: each segment's traffic speed ``c_s`` (m/s), or None for one speed.
    * ``lam``: the step ``lam`` between speed levels. A *level* is an index ``i`` (0 stopped,
      1 .. ``n_levels`` moving); its *speed level* is ``u = i * lam`` (no unit), and a bus at it moves
      ``u * c`` metres a second, ``c`` its ``traffic_mps`` (m/s at ``u = 1``). ``U = n_levels * lam``.
    * ``ud_min``, ``ud_max``: the speed range ``ud = [1, U - lam]`` (speed levels) that J's speed term
      pulls towards; ``speed_cost[i]`` is that term at level ``i``, ``(u - ud_min)^2 + (u - ud_max)^2``.
    * ``a1``, ``a2``, ``a3``: J's weights: on the riders waiting at the stops (``N_k(m)``), on the lag
      behind the desired position (``pd - P``) and on the speed term.
    * ``capacity`` (``B``), ``board_rate`` and ``alight_rate`` (the doors' ``l``, riders a second),
      ``board_time`` (the distribution of one rider's boarding time ``s``, or None under the rate rule)
      and ``board_hazard[e]`` (``P(s = e | s >= e)``, which the exact programs branch on): the doors.
    * ``period`` (the arrival batches' period, s), ``arrivals_start_s`` (per stop the last second
      without arrivals at start-up, or None), ``od`` (an origin-destination table is given) and
      ``destinations`` (each stop's destination draw with one, else None): the demand.
    * ``schedule_mode`` (``operations.mode = "schedule"``), ``extra_dwell`` (``extra_dwell_s``),
      ``max_hold`` (``max_hold_s``), ``max_late_dwell`` (``max_late_dwell_s``), ``late_from``
      (``late_from_s``, or ``extra_dwell_s`` where it is unset): the departure rule's
      settings, and ``service_start[h]`` the second bus ``h`` enters service (None: it never does).

    The traffic factor, the links' noise and the doors closing when ready are read by the rules in
    this module only (private attributes).
    """

    def __init__(self, scenario: Scenario, timetable: Timetable | None = None) -> None:
        self.scenario = scenario
        self.timetable = timetable if timetable is not None else build_timetable(scenario)
        route = scenario.route
        self.n_stops = scenario.n_stops
        self.n_buses = scenario.timetable.buses
        self.loop_m = route.loop_length_m
        self.theta = [s.position_m for s in route.stops]
        self.delta = route.zone_half_width_m
        self.lam = scenario.speed.level_step
        speeds = route.segment_speeds_mps
        self.segment_speeds: tuple[float, ...] | None = tuple(speeds) if speeds is not None else None
        self._factor_mps = scenario.traffic.factor_mps
        self._link_noise = scenario.traffic.link_time_cv > 0
        self._link_min_mps = scenario.traffic.min_mps
        self.n_levels = scenario.speed.n_levels
        self.ud_min = 1.0
        self.ud_max = scenario.speed.max_level - self.lam
        # the door's mean rate: board_rate_pps, or 1 / E[s] with boarding times per rider (the
        # certainty-equivalent controllers' fluid door); board_time is then the distribution of s
        self.board_rate = scenario.boarding.mean_board_rate_pps
        self.board_time = scenario.boarding.board_time_distribution()
        # P(s = e | s >= e) for e = 0 .. the longest boarding time (index 0 unused): the chance that a
        # second of door work completes a boarding, which the exact programs branch on
        bt = self.board_time
        self.board_hazard: tuple[float, ...] = () if bt is None else tuple(
            rules.boarding_hazard(bt, e) if e else 0.0 for e in range(int(bt.values[-1]) + 1))
        self.alight_rate = scenario.boarding.alight_rate_pps
        self.capacity = scenario.boarding.capacity
        self.schedule_mode = scenario.operations.mode == "schedule"
        self.extra_dwell = scenario.operations.extra_dwell_s
        self.max_hold = scenario.operations.max_hold_s
        # a bus boards nobody more at a street stop once ready there (headway mode only)
        self._close_doors = scenario.operations.close_doors_when_ready and scenario.operations.mode == "headway"
        self.max_late_dwell = scenario.operations.max_late_dwell_s
        self.late_from = scenario.operations.late_from
        self.period = scenario.demand.period_s
        self.a1, self.a2, self.a3 = scenario.cost.a1, scenario.cost.a2, scenario.cost.a3
        self.service_start = [self.timetable.service_start_s(h) for h in range(self.n_buses)]
        # pd(t) lookup tables, up to the end of service and the longest look-ahead past it; a later
        # second extends them (desired_table equals desired_position bit for bit, so their length
        # changes no value). Lists of Python floats, not arrays: the rules look single values up, and
        # indexing a list is several times cheaper than indexing an array and converting the element.
        last = int(self.timetable.end_s.max()) if self.timetable.n_trips else 0
        self._pd_until = 0
        self._pd: list[list[float]] = []
        self._extend_pd(last + rules.MAX_HORIZON_S + 1)
        # (arrival, departure) of every bus's every trip at every stop, for schedule_of()
        tt = self.timetable
        self._schedules: list[list[tuple[tuple[int, int], ...]]] = [
            [tuple(zip(tt.arrival_s[n].tolist(), tt.departure_s[n].tolist(), strict=True)) for n in trips]
            for trips in tt.bus_trips
        ]
        self._service_times = {s for s in self.service_start if s is not None}
        self.speed_cost = [rules.speed_cost(i, self.lam, self.ud_min, self.ud_max) for i in range(self.n_levels + 1)]
        self._alight_cache: dict[tuple[int, int], CountDistribution] = {}
        self._alight_paper = scenario.alighting.distribution()
        # Origin-destination alighting: each stop's destination distribution (its od row), or None.
        self.od = scenario.alighting.od is not None
        self.destinations: list[CountDistribution] | None = (
            [scenario.alighting.destination_distribution(m) for m in range(self.n_stops)] if self.od else None)
        # Start-up (safestop.model.startup): the last second of each stop without arrivals, or None. The
        # controllers' expectation reads batch_distribution(), so it knows the stop is still empty.
        self._batches = BatchDistributions(scenario, self.timetable)
        self.arrivals_start_s = self._batches.start_s

    def _extend_pd(self, until_s: int) -> None:
        """Make the pd tables cover every second up to ``until_s``."""
        self._pd_until = until_s
        self._pd = [self.timetable.desired_table(h, until_s).tolist() for h in range(self.n_buses)]

    def batch_distribution(self, stop: int, t_s: int) -> CountDistribution:
        """Distribution of the arrival batch at ``stop`` at the batch time ``t_s`` (cached)."""
        return self._batches.at(stop, t_s)

    def alighting_distribution(self, stop: int, onboard: int) -> CountDistribution:
        """The alighting draw at ``stop`` of a bus arriving with ``onboard`` riders (cached; capped by the caller)."""
        share = self.scenario.alighting.share_at(stop)
        if share is None:
            return self._alight_paper
        key = (stop, int(onboard))
        dist = self._alight_cache.get(key)
        if dist is None:
            dist = rules.alighting_distribution(int(onboard), share, self._alight_paper)
            self._alight_cache[key] = dist
        return dist

    def desired_position(self, bus: int, t_s: int) -> float:
        """pd(t) of ``bus`` (the timetable's desired position)."""
        if 0 <= t_s <= self._pd_until:
            return self._pd[bus][t_s]
        if t_s < 0:
            return self.timetable.desired_position(bus, t_s)
        self._extend_pd(max(t_s, 2 * self._pd_until))
        return self._pd[bus][t_s]

    def desired_track(self, bus: int, t0_s: int, n_s: int) -> list[float]:
        """Pd of ``bus`` at seconds ``t0_s, ..., t0_s + n_s`` (a controller problem's track)."""
        if t0_s >= 0 and t0_s + n_s > self._pd_until:
            self._extend_pd(max(t0_s + n_s, 2 * self._pd_until))
        if t0_s >= 0:
            return self._pd[bus][t0_s:t0_s + n_s + 1]
        return [self.desired_position(bus, k) for k in range(t0_s, t0_s + n_s + 1)]

    def zone_start(self, bus: BusState) -> float:
        """Cumulative position where the zone of the bus's next stop begins."""
        return rules.zone_start_m(bus.ordinal, bus.stop, self.theta[bus.stop], self.loop_m, self.delta)

    def schedule_of(self, bus: BusState) -> tuple[int, int] | None:
        """(scheduled arrival, departure) of the stop the bus is at or heading to."""
        trips = self._schedules[bus.index]
        ordinal = bus.ordinal
        return trips[ordinal][bus.stop] if 0 <= ordinal < len(trips) else None

    def link_max_mps(self, segment: int) -> float:
        """The fastest a bus may run ``segment`` at level 1: its lam step must fit the zone (link noise's bound)."""
        top = self.scenario.max_traffic_mps
        if self.segment_speeds is None:
            return top
        return self.segment_speeds[segment] * top / self._factor_mps

    def segment_mps(self, bus: BusState, segment: int) -> float:
        """The bus's metres a second at level 1 on ``segment`` (stop ``segment`` to the next).

        ``c_s * f[h]`` (:func:`safestop.model.rules.segment_mps`) with per-segment speeds; without them the
        bus's ``traffic_mps``, the one speed of the whole loop.
        """
        speeds = self.segment_speeds
        if speeds is None:
            return bus.traffic_mps
        return rules.segment_mps(speeds[segment], bus.traffic_draw_mps, self._factor_mps)

    def braking_ok(self, level: int, distance_m: float, traffic_mps: float) -> bool:
        """Whether a bus choosing ``level`` now can still brake, one step a second, to enter at lam."""
        return rules.braking_ok(level, distance_m, self.lam * traffic_mps)

    def feasible_levels(self, state: PlantState, bus: BusState) -> tuple[int, ...]:
        """Every level the rules allow ``bus`` to choose at ``state.t_s``."""
        if bus.mode == MOVE:
            stop = bus.stop
            distance = rules.zone_start_m(bus.ordinal, stop, self.theta[stop], self.loop_m, self.delta) - bus.position_m
            return rules.moving_levels(bus.level, self.n_levels, distance, self.lam * bus.traffic_mps)
        if bus.mode == DWELL:
            return self.departure_options(state, bus)
        return (0,)

    def departure_options(self, state: PlantState, bus: BusState) -> tuple[int, ...]:
        """(0,) stay, (1,) depart now, (0, 1) the policy's choice (headway mode)."""
        sched = self.schedule_of(bus)
        if sched is None:
            return (0,)  # parked after the last trip
        stop = bus.stop
        done = bus.door_closed or rules.doors_done(bus.to_alight, state.queues[stop], bus.onboard, self.capacity)
        return rules.OPTIONS[rules.departure_option(
            state.t_s, bus.arrival_s, sched[0], sched[1], bus.to_alight, done, self.schedule_mode or stop == 0,
            self.extra_dwell, self.max_hold, self.max_late_dwell, self.late_from)]

    def step_cost(self, state: PlantState, levels: Sequence[int]) -> float:
        """The paper's J at ``state.t_s`` for the chosen levels."""
        cost = self.a1 * sum(state.queues)
        t, a2, a3, speed_cost = state.t_s, self.a2, self.a3, self.speed_cost
        for bus, level in zip(state.buses, levels, strict=True):
            mode = bus.mode
            if mode == GARAGE:
                continue
            cost += a2 * (self.desired_position(bus.index, t) - bus.position_m)
            if not (mode == DWELL and bus.stop == 0):
                cost += a3 * speed_cost[level]
        return cost


def initial_state(model: PlantModel, exo: Exogenous) -> PlantState:
    """State at t = 0: buses due at 0 s at the depot, the first arrival batch at every stop."""
    state = PlantState(0, [BusState(h) for h in range(model.n_buses)], [0] * model.n_stops)
    if model.od:
        state.boarders = [0] * model.n_stops
        for bus in state.buses:
            bus.onboard_to = (0,) * model.n_stops
    _enter_service(model, state, exo, None)
    for m in range(model.n_stops):
        state.queues[m] += exo.arrivals(m, 0)
    return state


def _enter_service(model: PlantModel, state: PlantState, exo: Exogenous, events: list[Event] | None) -> None:
    if state.t_s not in model._service_times:
        return
    for bus in state.buses:
        if bus.mode == GARAGE and model.service_start[bus.index] == state.t_s:
            bus.mode, bus.ordinal, bus.stop, bus.arrival_s = DWELL, 0, 0, state.t_s
            bus.traffic_draw_mps = bus.traffic_mps = exo.traffic(bus.index, 0)
            if events is not None:
                events.append(Arrived(bus.index, 0, state.t_s))


def advance(
    model: PlantModel,
    state: PlantState,
    levels: Sequence[int],
    exo: Exogenous,
    events: list[Event] | None = None,
) -> float:
    """Apply ``levels`` for second ``state.t_s`` in place; return that second's cost J.

    Order within the second: stopping buses arrive (and draw their alighting), dwelling buses
    alight and board first-come first-served, departing and moving buses move, new passengers
    arrive at the start of the next second.
    """
    if len(levels) != len(state.buses):
        raise InfeasibleActionError(f"expected {len(state.buses)} levels, one per bus, got {len(levels)}")
    for bus, level in zip(state.buses, levels, strict=True):
        allowed = model.feasible_levels(state, bus)
        if level not in allowed:
            raise InfeasibleActionError(
                f"bus {bus.index} at t={state.t_s} s: level {level} is not feasible, allowed {list(allowed)}"
            )
    if model.od:
        _complete_od_state(model, state)
    cost = model.step_cost(state, levels)
    t = state.t_s
    dwellers = []
    for bus, level in zip(state.buses, levels, strict=True):
        if level == 0:
            if bus.mode == MOVE:
                _arrive(model, bus, t, exo, events)
            if bus.mode == DWELL:
                dwellers.append(bus)
    if len(dwellers) > 1:
        dwellers.sort(key=lambda b: (b.arrival_s, b.index))
    for bus in dwellers:
        if model._close_doors and bus.stop != 0 and not bus.door_closed and rules.doors_done(
                bus.to_alight, state.queues[bus.stop], bus.onboard, model.capacity):
            bus.door_closed = True  # ready at the start of this second: it boards nobody more here
        _serve(model, state, bus, exo, events)
    for bus, level in zip(state.buses, levels, strict=True):
        if bus.mode == DWELL and level == 1:
            if events is not None:
                events.append(Departed(bus.index, bus.stop, t, state.queues[bus.stop]))
            bus.mode = MOVE
            if model.od and bus.to_alight:  # riders a forced departure did not let off alight at the next stop
                bus.onboard_to = rules.od_depart(bus.onboard_to, bus.to_alight, (bus.stop + 1) % model.n_stops)
            if model.segment_speeds is not None:  # onto the segment from this stop: its own step
                bus.traffic_mps = rules.segment_mps(model.segment_speeds[bus.stop], bus.traffic_draw_mps,
                                                    model._factor_mps)
            if model._link_noise:  # per-link noise: this run's speed on the segment
                base = bus.traffic_mps if model.segment_speeds is not None else bus.traffic_draw_mps
                g = exo.link_time_factor(bus.index, bus.ordinal, bus.stop)
                bus.traffic_mps = min(max(base / g, model._link_min_mps), model.link_max_mps(bus.stop))
            bus.stop = (bus.stop + 1) % model.n_stops
            bus.board_credit = bus.alight_credit = 0.0
            bus.board_elapsed_s = 0
            bus.door_closed = False
            bus.to_alight = 0  # riders a forced departure did not let off ride on (with od: retargeted above)
        if bus.mode == MOVE:
            bus.level = level
            bus.position_m += rules.move_m(level, model.lam, bus.traffic_mps)
    state.t_s = t + 1
    _enter_service(model, state, exo, events)
    if state.t_s % model.period == 0:
        for m in range(model.n_stops):
            n = exo.arrivals(m, state.t_s)
            state.queues[m] += n
            if events is not None and n:
                events.append(PassengersArrived(m, state.t_s, n))
    return cost


def _complete_od_state(model: PlantModel, state: PlantState) -> None:
    """Give a state built without the OD fields (a test's, an observer's) empty ones, or refuse it.

    A bus with riders on board whose destinations the state does not hold cannot be run.
    """
    n = model.n_stops
    if len(state.boarders) != n:
        state.boarders = [0] * n
    for bus in state.buses:
        if len(bus.onboard_to) != n:
            if bus.onboard != bus.to_alight:
                raise ValueError(f"bus {bus.index} has {bus.onboard - bus.to_alight} riders on board and no "
                                 f"destinations for them (BusState.onboard_to must hold {n} counts with alighting.od)")
            bus.onboard_to = (0,) * n
        elif sum(bus.onboard_to) + bus.to_alight != bus.onboard:
            raise ValueError(f"bus {bus.index}: onboard_to {list(bus.onboard_to)} and to_alight {bus.to_alight} "
                             f"must add up to the {bus.onboard} riders on board")


def _arrive(model: PlantModel, bus: BusState, t: int, exo: Exogenous, events: list[Event] | None) -> None:
    bus.mode, bus.level, bus.arrival_s = DWELL, 0, t
    stop = bus.stop
    if stop == 0:
        bus.ordinal += 1
        if events is not None:
            events.append(Arrived(bus.index, 0, t))
            if bus.onboard:
                # Stamped with the arrival second like any other alighting in it, so the riders
                # are off from t + 1 s, the first state in which the bus holds none of them.
                events.append(Alighted(bus.index, 0, t, bus.onboard))
        bus.onboard, bus.to_alight = rules.riders_at_arrival(0, bus.onboard, 0)
        if model.od:
            bus.onboard_to = rules.od_arrival(0, 0, bus.onboard_to)[2]
        if model.timetable.trip_of(bus.index, bus.ordinal) is not None:
            bus.traffic_draw_mps = draw = exo.traffic(bus.index, bus.ordinal)
            if model.segment_speeds is None:
                bus.traffic_mps = draw  # with segment speeds, set as the bus departs onto segment 0
        return
    if model.od:  # origin-destination alighting: exactly the riders bound for this stop, no draw
        bus.onboard, bus.to_alight, bus.onboard_to = rules.od_arrival(stop, bus.onboard, bus.onboard_to)
        bus.visits += 1
        if events is not None:
            events.append(Arrived(bus.index, stop, t))
        return
    # The rule's draw: the bus's visit-th uniform, through the stop's distribution for its load (it
    # depends on the load only with alighting shares, the paper's A otherwise), capped on board.
    drawn = exo.alighting(bus.index, bus.visits, model.alighting_distribution(stop, bus.onboard))
    bus.onboard, bus.to_alight = rules.riders_at_arrival(stop, bus.onboard, drawn)
    bus.visits += 1
    if events is not None:
        events.append(Arrived(bus.index, stop, t))


def _serve(model: PlantModel, state: PlantState, bus: BusState, exo: Exogenous, events: list[Event] | None) -> None:
    """One second of alighting and boarding (separate doors) at the bus's stop."""
    stop = bus.stop
    if bus.to_alight:  # the alighting rule changes nothing without riders to let off: skip the call
        n, bus.alight_credit = rules.alight_step(bus.to_alight, bus.alight_credit, model.alight_rate)
        if n:
            bus.to_alight -= n
            bus.onboard -= n
            if events is not None:
                events.append(Alighted(bus.index, stop, state.t_s, n))
    queue = state.queues[stop]
    # a trip to run (not parked), and the door open (operations.close_doors_when_ready)
    can_board = 0 <= bus.ordinal < len(model._schedules[bus.index]) and not bus.door_closed
    if model.board_time is None:
        n, bus.board_credit = rules.board_step(queue, model.capacity - bus.onboard, bus.board_credit,
                                               model.board_rate, can_board)
        boarding_time_s = 0
    else:
        n, boarding_time_s = _board_per_rider(model, bus, queue, can_board, exo)
    if n:
        bus.onboard += n
        state.queues[stop] = queue - n
        destinations: tuple[int, ...] = ()
        if model.od:
            destinations = _draw_destinations(model, state, stop, n, exo)
            bus.onboard_to = rules.od_board(bus.onboard_to, destinations)
        if events is not None:
            events.append(Boarded(bus.index, stop, state.t_s, n, boarding_time_s, destinations=destinations))


def _draw_destinations(model: PlantModel, state: PlantState, stop: int, n: int, exo: Exogenous) -> tuple[int, ...]:
    """The destinations of the next ``n`` riders to board at ``stop``: the k-th boarder there takes draw k."""
    assert model.destinations is not None
    dist = model.destinations[stop]
    first = state.boarders[stop]
    state.boarders[stop] = first + n
    return tuple(exo.destination(stop, k, dist) for k in range(first, first + n))


def _board_per_rider(model: PlantModel, bus: BusState, queue: int, can_board: bool,
                     exo: Exogenous) -> tuple[int, int]:
    """One second of the boarding door with boarding times per rider: (riders on, 0 or 1; door seconds).

    The rule is :func:`safestop.model.rules.board_time_step` and ``board_time_end``. The door's
    elapsed seconds live in ``bus.board_elapsed_s`` between seconds; the returned door seconds are the
    elapsed time after this second, so with a rider on they are its boarding time. The rider's draw
    is the bus's ``boardings``-th boarding's (counted from 0 over the run, as the boarding starts).
    """
    assert model.board_time is not None
    worked = rules.board_time_step(queue, model.capacity - bus.onboard, bus.board_elapsed_s, can_board)
    if not worked:
        bus.board_elapsed_s = 0
        return 0, 0
    if worked == 1:  # the door was free: this second starts the bus's next boarding
        bus.boardings += 1
    done = exo.boarding_done(bus.index, bus.boardings - 1, worked, model.board_time)
    n, elapsed = rules.board_time_end(worked, done)
    bus.board_elapsed_s = elapsed
    return n, worked


def transition(
    model: PlantModel, state: PlantState, levels: Sequence[int], exo: Exogenous
) -> tuple[PlantState, float]:
    """The pure transition: the next state (a new object) and the cost of this second."""
    nxt = state.copy()
    cost = advance(model, nxt, levels, exo)
    return nxt, cost


def levels_as_speeds(model: PlantModel, levels: Sequence[int]) -> np.ndarray:
    """Speed levels u (not indices) of ``levels``."""
    speeds: np.ndarray = np.asarray(levels, dtype=float) * model.lam
    return speeds
