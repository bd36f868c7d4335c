"""One test per rule of SPEC.md, on hand-built states and scripted passenger processes.

Unless a test says otherwise the scenario is the paper's ``bellaire``: a 2400 m loop, the depot
and stops at 600, 1200 and 1800 m, zones of +-5 m, levels 0..2 in steps of 0.5 (level indices
0..4) and c = 5 m/s, so one level step moves a bus 2.5 m a second. Trip 0 is scheduled at the
depot 0-30 s, stop 1 150-170 s, stop 2 290-320 s, stop 3 440-465 s and back at 585 s.
"""

from __future__ import annotations

from fractions import Fraction

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safestop.errors import InfeasibleActionError
from safestop.model import rules
from safestop.model.events import Alighted, Arrived, Boarded, Departed, Event, PassengersArrived
from safestop.model.plant import (
    DWELL,
    GARAGE,
    MOVE,
    BusState,
    PlantModel,
    PlantState,
    advance,
    initial_state,
    transition,
)
from safestop.model.randomness import ExogenousProcess
from safestop.model.scenario import AlightingConfig
from safestop.policies.baseline import TimetablePolicy

STEP_M = 2.5  # lam * c in bellaire: metres per level index per second


def blank_state(model: PlantModel, t_s: int) -> PlantState:
    """Every bus in the garage, every queue empty."""
    return PlantState(t_s, [BusState(h) for h in range(model.n_buses)], [0] * model.n_stops)


def put_dwelling(model: PlantModel, state: PlantState, stop: int, arrival_s: int, *, bus: int = 0,
                 ordinal: int = 0, onboard: int = 0, to_alight: int = 0, traffic_mps: float = 5.0) -> BusState:
    """Bus ``bus`` standing at ``stop`` (arrived at ``arrival_s``) on its ``ordinal``-th trip."""
    b = state.buses[bus]
    b.mode, b.stop, b.ordinal, b.arrival_s, b.level = DWELL, stop, ordinal, arrival_s, 0
    b.position_m = ordinal * model.loop_m + model.theta[stop]
    b.onboard, b.to_alight, b.traffic_mps, b.traffic_draw_mps = onboard, to_alight, traffic_mps, traffic_mps
    return b


def put_moving(model: PlantModel, state: PlantState, next_stop: int, distance_m: float, level: int, *,
               bus: int = 0, ordinal: int = 0, onboard: int = 0, traffic_mps: float = 5.0) -> BusState:
    """Bus ``bus`` moving at ``level`` ``distance_m`` before the zone of ``next_stop`` (0: negative = inside)."""
    b = state.buses[bus]
    b.mode, b.stop, b.ordinal, b.level = MOVE, next_stop, ordinal, level
    b.onboard, b.traffic_mps, b.traffic_draw_mps = onboard, traffic_mps, traffic_mps
    b.position_m = model.zone_start(b) - distance_m
    return b


def feasible(model: PlantModel, state: PlantState, bus: int = 0) -> tuple[int, ...]:
    return model.feasible_levels(state, state.buses[bus])


def assert_refused(model: PlantModel, state: PlantState, levels: list[int], exo: object) -> None:
    """``advance`` refuses ``levels`` with InfeasibleActionError and leaves the state exactly as it was."""
    before = state.key()
    with pytest.raises(InfeasibleActionError, match=r"level -?\d+ is not feasible"):
        advance(model, state, levels, exo)  # type: ignore[arg-type]
    assert state.key() == before


def departure_second(driver_obj: object, stop: int) -> int:
    (ev,) = [e for e in driver_obj.of_kind(Departed) if e.stop == stop]  # type: ignore[attr-defined]
    return int(ev.t_s)


# --- departure never before schedule ---------------------------------------------------------------


def test_departure_never_before_schedule(bellaire, scripted):
    model, exo = PlantModel(bellaire), scripted()
    state = blank_state(model, 100)
    put_dwelling(model, state, 1, arrival_s=100)  # 50 s early; scheduled departure 170 s
    for t in range(100, 170):
        state.t_s = t
        assert feasible(model, state) == (0,)
        assert_refused(model, state, [1], exo)
    state.t_s = 170
    assert feasible(model, state) == (1,)


def test_departure_never_before_schedule_when_driving_flat_out(bellaire, scripted, driver):
    """A bus driven as fast as the rules allow reaches every stop early and still leaves on time."""
    model, exo = PlantModel(bellaire), scripted(alight_default=1)
    drv = driver(model, initial_state(model, exo), exo)
    drv.run(1200, driver.highest)
    arrivals = {(ev.stop, ev.t_s) for ev in drv.of_kind(Arrived)}
    departures = [(ev.stop, ev.t_s) for ev in drv.of_kind(Departed)]
    assert len(departures) == 8  # two round trips
    tt = model.timetable
    for k, (stop, t_dep) in enumerate(departures):
        trip = k // model.n_stops
        assert t_dep == tt.departure_s[trip, stop]
    # arriving early: stop 1 is 600 m away, 240 s of schedule, at most 10 m/s
    assert min(t for stop, t in arrivals if stop == 1) < tt.arrival_s[0, 1]


# --- on time: leaves at d with a queue; extra_dwell lets it wait -------------------------------------


def test_on_time_bus_leaves_at_departure_time_and_leaves_the_queue_behind(bellaire, scripted, driver):
    model, exo = PlantModel(bellaire), scripted()
    state = blank_state(model, 150)
    state.queues[1] = 30
    put_dwelling(model, state, 1, arrival_s=150)  # on time; departure due at 170 s
    drv = driver(model, state, exo)
    drv.run(20)
    assert state.buses[0].mode == DWELL
    assert state.buses[0].onboard == 10  # 20 s at 0.5 passengers a second
    assert feasible(model, state) == (1,)  # 20 still queue, extra_dwell is 0: it goes
    drv.step([1])
    (dep,) = drv.of_kind(Departed)
    assert dep == Departed(bus=0, stop=1, t_s=170, left_behind=20)
    assert state.queues[1] == 20 and state.buses[0].mode == MOVE and state.buses[0].stop == 2


def test_extra_dwell_lets_an_on_time_bus_wait_for_the_queue(make_scenario, scripted, driver):
    model = PlantModel(make_scenario(operations={"extra_dwell_s": 10}))
    exo = scripted()
    state = blank_state(model, 150)
    state.queues[1] = 30
    put_dwelling(model, state, 1, arrival_s=150)
    drv = driver(model, state, exo)
    drv.run(31)  # stays until 180 s = d + extra_dwell, boarding all the while
    assert departure_second(drv, 1) == 180
    assert state.buses[0].onboard == 15


def test_extra_dwell_bus_leaves_as_soon_as_the_queue_is_empty(make_scenario, scripted, driver):
    model = PlantModel(make_scenario(operations={"extra_dwell_s": 10}))
    state = blank_state(model, 150)
    state.queues[1] = 12
    put_dwelling(model, state, 1, arrival_s=150)
    drv = driver(model, state, scripted())
    drv.run(30)
    # 10 board by 170 s, the last two at 171 and 173 s; the queue is empty from 174 s
    assert departure_second(drv, 1) == 174
    assert state.buses[0].onboard == 12


# --- zone entry at lam, braking ----------------------------------------------------------------------


def test_zone_entry_only_at_level_lam(bellaire, scripted, driver):
    """Driven flat out, a bus enters every zone at level index 1 and must stop there."""
    model, exo = PlantModel(bellaire), scripted()
    drv = driver(model, initial_state(model, exo), exo)
    entries = 0
    for _ in range(1200):
        bus = drv.state.buses[0]
        was_moving, level = bus.mode == MOVE, bus.level
        in_zone_before = was_moving and feasible(model, drv.state) == (0,)
        drv.run(1, driver.highest)
        bus = drv.state.buses[0]
        if was_moving and not in_zone_before and bus.mode == MOVE and feasible(model, drv.state) == (0,):
            entries += 1
            assert bus.level == 1, f"entered a zone at level {bus.level} (t={drv.state.t_s})"
            assert level in (1, 2)
            loop_pos = bus.position_m % model.loop_m
            theta = model.theta[bus.stop]
            assert min(abs(loop_pos - theta), model.loop_m - abs(loop_pos - theta)) < model.delta + 1e-9
    assert entries == 8


def test_in_the_zone_the_bus_stops(bellaire, scripted):
    model, exo = PlantModel(bellaire), scripted()
    state = blank_state(model, 140)
    put_moving(model, state, 1, distance_m=-2.0, level=1)  # 2 m into the zone of stop 1
    assert feasible(model, state) == (0,)
    assert_refused(model, state, [1], exo)
    advance(model, state, [0], exo)
    assert state.buses[0].mode == DWELL and state.buses[0].stop == 1 and state.buses[0].arrival_s == 140


@pytest.mark.parametrize(
    ("level", "distance_m", "allowed"),
    [
        # from level i the bus then needs i-1, ..., 2 before the zone: 2.5 m * (i(i+1)/2 - 1)
        (4, 30.0, (3, 4)),
        (4, 22.5, (3,)),  # level 4 needs 22.5 m strictly: refused at exactly 22.5 m
        (4, 22.6, (3, 4)),
        (3, 12.5, (2,)),
        (3, 12.6, (2, 3)),  # level 4 would need 22.5 m
        (3, 22.6, (2, 3, 4)),
        (2, 5.0, (1,)),
        (2, 5.1, (1, 2)),
        (2, 12.6, (1, 2, 3)),
        (1, 5.0, (1,)),  # level 2 needs more than 5 m
        (1, 0.1, (1,)),
    ],
)
def test_braking_refuses_levels_the_bus_could_not_brake_from(bellaire, scripted, level, distance_m, allowed):
    model, exo = PlantModel(bellaire), scripted()
    state = blank_state(model, 200)
    put_moving(model, state, 2, distance_m=distance_m, level=level)
    assert feasible(model, state) == allowed
    for refused in set(range(-1, model.n_levels + 2)) - set(allowed):
        assert_refused(model, state, [refused], exo)


def test_braking_from_the_top_level_reaches_the_zone_at_lam(bellaire, scripted, driver):
    model, exo = PlantModel(bellaire), scripted()
    state = blank_state(model, 200)
    put_moving(model, state, 2, distance_m=22.6, level=4)
    drv = driver(model, state, exo)
    levels = []
    while state.buses[0].mode == MOVE:
        levels.append(driver.highest(model, state)[0])
        drv.step(levels[-1:])
    assert levels == [4, 3, 2, 1, 0]
    assert state.buses[0].position_m - model.zone_start(state.buses[0]) == pytest.approx(-0.1 + 25.0 - 22.5)


# --- level changes by at most one step, never 0 between stops ------------------------------------------


@pytest.mark.parametrize(("level", "allowed"), [(1, (1, 2)), (2, (1, 2, 3)), (3, (2, 3, 4)), (4, (3, 4))])
def test_level_changes_by_at_most_one_step_and_never_to_zero(bellaire, scripted, level, allowed):
    model, exo = PlantModel(bellaire), scripted()
    state = blank_state(model, 200)
    put_moving(model, state, 2, distance_m=400.0, level=level)
    assert feasible(model, state) == allowed
    for refused in {0, level - 2, level + 2} - set(allowed):
        assert_refused(model, state, [refused], exo)


def test_a_departing_bus_leaves_at_lam(bellaire, scripted):
    model, exo = PlantModel(bellaire), scripted()
    state = blank_state(model, 170)
    bus = put_dwelling(model, state, 1, arrival_s=150)
    start = bus.position_m
    advance(model, state, [1], exo)
    assert bus.mode == MOVE and bus.level == 1 and bus.stop == 2
    assert bus.position_m == start + STEP_M
    assert feasible(model, state) == (1, 2)


def test_advance_wants_one_level_per_bus(bellaire, scripted):
    model, exo = PlantModel(bellaire), scripted()
    state = initial_state(model, exo)
    with pytest.raises(InfeasibleActionError, match="one per bus"):
        advance(model, state, [0, 0], exo)


# --- capacity ----------------------------------------------------------------------------------------


def test_capacity_is_never_exceeded_and_a_full_bus_leaves_the_rest(make_scenario, scripted, driver):
    model = PlantModel(make_scenario(boarding={"capacity": 3, "board_rate_pps": 1.0}))
    state = blank_state(model, 150)
    state.queues[1] = 5
    put_dwelling(model, state, 1, arrival_s=150)
    drv = driver(model, state, scripted())
    drv.run(20)  # full at 153 s, nothing more boards; scheduled departure 170 s
    assert state.buses[0].onboard == 3 and state.queues[1] == 2
    assert [ev.t_s for ev in drv.of_kind(Boarded)] == [150, 151, 152]
    assert feasible(model, state) == (1,)
    drv.step([1])
    assert drv.of_kind(Departed)[0].left_behind == 2  # two left behind


def test_a_late_full_bus_leaves_as_soon_as_it_is_full(make_scenario, scripted, driver):
    model = PlantModel(make_scenario(boarding={"capacity": 3, "board_rate_pps": 1.0}))
    state = blank_state(model, 200)
    state.queues[1] = 50
    put_dwelling(model, state, 1, arrival_s=200)  # 50 s late: forced departure only at 220 s
    drv = driver(model, state, scripted())
    drv.run(10)
    assert departure_second(drv, 1) == 203


# --- boarding and alighting rates ----------------------------------------------------------------------


@pytest.mark.parametrize("rate", ["0.5", "0.3", "1", "1.5", "2.5", "0.25"])
def test_boarding_at_rate_l_with_fractional_rates_accumulating(make_scenario, scripted, driver, rate):
    model = PlantModel(make_scenario(boarding={"board_rate_pps": float(rate)}))
    state = blank_state(model, 150)
    state.queues[1] = 100
    put_dwelling(model, state, 1, arrival_s=150)
    drv = driver(model, state, scripted())
    boarded = []
    for _ in range(20):
        drv.step([0])
        boarded.append(state.buses[0].onboard)
    r = Fraction(rate)
    assert boarded == [int(r * (s + 1)) for s in range(20)]


def test_half_a_passenger_a_second_is_one_every_two_seconds(bellaire, scripted, driver):
    model = PlantModel(bellaire)
    state = blank_state(model, 150)
    state.queues[1] = 4
    put_dwelling(model, state, 1, arrival_s=150)
    drv = driver(model, state, scripted())
    drv.run(10)
    assert [ev.t_s for ev in drv.of_kind(Boarded)] == [151, 153, 155, 157]


def test_three_tenths_a_second_boards_at_the_fourth_seventh_tenth_and_fourteenth_second(make_scenario, scripted,
                                                                                          driver):
    model = PlantModel(make_scenario(boarding={"board_rate_pps": 0.3}))
    state = blank_state(model, 150)
    state.queues[1] = 4
    put_dwelling(model, state, 1, arrival_s=150)
    drv = driver(model, state, scripted())
    drv.run(20)
    assert [ev.t_s - 150 for ev in drv.of_kind(Boarded)] == [3, 6, 9, 13]


@pytest.mark.parametrize("rate", ["0.5", "0.3", "1", "2.5"])
def test_alighting_at_rate_l(make_scenario, scripted, driver, rate):
    model = PlantModel(make_scenario(boarding={"alight_rate_pps": float(rate)}, route={"stops": [
        {"name": "Depot", "position_m": 0.0, "dwell_s": 30},
        {"name": "Stop 1", "position_m": 600.0, "dwell_s": 60},
        {"name": "Stop 2", "position_m": 1200.0, "dwell_s": 30},
        {"name": "Stop 3", "position_m": 1800.0, "dwell_s": 25},
    ]}))
    state = blank_state(model, 150)
    put_dwelling(model, state, 1, arrival_s=150, onboard=80, to_alight=60)
    drv = driver(model, state, scripted())
    onboard = []
    for _ in range(20):
        drv.step([0])
        onboard.append(state.buses[0].onboard)
    r = Fraction(rate)
    assert onboard == [80 - min(60, int(r * (s + 1))) for s in range(20)]


def test_boarding_never_outpaces_the_rate_after_a_short_queue(make_scenario, scripted, driver):
    """Door time not used (the queue ran out) is not banked: a new batch boards at rate l, not faster."""
    model = PlantModel(make_scenario(boarding={"board_rate_pps": 2.0}))
    exo = scripted(arrivals={(1, 60): 10})
    state = blank_state(model, 59)
    state.queues[1] = 1
    put_dwelling(model, state, 1, arrival_s=40)  # early at stop 1 (due 150 s)
    drv = driver(model, state, exo)
    drv.run(8)
    per_second = [ev.n for ev in drv.of_kind(Boarded)]
    assert per_second == [1, 2, 2, 2, 2, 2]


def test_boarding_and_alighting_use_separate_doors_in_the_same_second(make_scenario, scripted, driver):
    model = PlantModel(make_scenario(boarding={"board_rate_pps": 1.0, "alight_rate_pps": 1.0}))
    state = blank_state(model, 150)
    state.queues[1] = 3
    put_dwelling(model, state, 1, arrival_s=150, onboard=5, to_alight=3)
    drv = driver(model, state, scripted())
    events = drv.step([0])
    assert [type(ev) for ev in events] == [Alighted, Boarded]
    assert state.buses[0].onboard == 5


# --- first come first served between buses ----------------------------------------------------------


@pytest.mark.parametrize(("arrival_0", "arrival_1", "first"), [(160, 155, 1), (155, 160, 0), (158, 158, 0)])
def test_first_come_first_served_between_two_buses_at_one_stop(make_scenario, scripted, arrival_0, arrival_1, first):
    model = PlantModel(make_scenario(timetable={"buses": 2}, boarding={"board_rate_pps": 1.0}))
    exo = scripted()
    state = blank_state(model, 161)
    state.queues[1] = 1
    put_dwelling(model, state, 1, arrival_s=arrival_0, bus=0)
    put_dwelling(model, state, 1, arrival_s=arrival_1, bus=1)
    events: list[Event] = []
    advance(model, state, [0, 0], exo, events)
    assert [ev.bus for ev in events if isinstance(ev, Boarded)] == [first]
    assert state.buses[first].onboard == 1 and state.buses[1 - first].onboard == 0


def test_the_bus_that_reaches_a_stop_first_boards_first_when_bunched(make_scenario, scripted, driver):
    model = PlantModel(make_scenario(timetable={"buses": 2}, boarding={"board_rate_pps": 1.0}))
    exo = scripted()
    state = blank_state(model, 150)
    state.queues[1] = 3
    put_moving(model, state, 1, distance_m=-1.0, level=1, bus=1)  # bus 1 in the zone, stops now
    put_moving(model, state, 1, distance_m=1.0, level=1, bus=0)  # bus 0 enters the zone this second
    drv = driver(model, state, exo)
    drv.step([1, 0])
    drv.step([0, 0])
    drv.step([0, 0])
    # bus 1 stops at 150 s and boards alone; at 151 s both stand there and bus 1, there first, boards first
    assert [(ev.bus, ev.t_s) for ev in drv.of_kind(Boarded)] == [(1, 150), (1, 151), (0, 151)]
    assert state.buses[1].onboard == 2 and state.buses[0].onboard == 1 and state.queues[1] == 0


# --- depot turnaround ---------------------------------------------------------------------------------


def test_depot_turnaround(bellaire, scripted, driver):
    model = PlantModel(bellaire)
    exo = scripted(traffic={(0, 1): 4.0})
    state = blank_state(model, 575)
    put_moving(model, state, 0, distance_m=1.0, level=1, onboard=7)  # 10 s early back at the depot
    drv = driver(model, state, exo)
    drv.step([1])  # into the depot's zone
    drv.step([0])  # arrives at 576 s
    bus = state.buses[0]
    assert bus.mode == DWELL and bus.stop == 0 and bus.arrival_s == 576
    assert bus.onboard == 0 and bus.to_alight == 0  # every rider leaves on arrival
    assert bus.ordinal == 1 and model.timetable.trip_of(0, bus.ordinal) == 1  # the trip counter advanced
    assert bus.traffic_mps == 4.0 and (0, 1) in exo.traffic_calls  # traffic redrawn for the new trip
    assert drv.of_kind(Alighted) == [Alighted(bus=0, stop=0, t_s=576, n=7)]
    assert exo.alighting_calls == []  # no alighting draw at the depot: everyone leaves
    # the next trip departs at its scheduled time, 585 + 30 s, not before
    while state.t_s < 615:
        assert feasible(model, state) == (0,)
        drv.step([0])
    assert feasible(model, state) == (1,)
    drv.step([1])
    assert bus.mode == MOVE and bus.stop == 1 and bus.ordinal == 1


def test_a_late_bus_at_the_depot_gets_its_layover(bellaire, scripted, driver):
    model = PlantModel(bellaire)
    state = blank_state(model, 600)
    state.queues[0] = 40
    put_dwelling(model, state, 0, arrival_s=600, ordinal=1)  # back 15 s late; layover 30 s
    drv = driver(model, state, scripted())
    drv.run(40)
    assert departure_second(drv, 0) == 630


def test_after_its_last_trip_a_bus_parks_at_the_depot(make_scenario, scripted, driver):
    model = PlantModel(make_scenario(timetable={"service_span_s": 585}))
    assert model.timetable.n_trips == 1
    state = blank_state(model, 580)
    state.queues[0] = 5
    put_moving(model, state, 0, distance_m=-1.0, level=1, onboard=3)
    drv = driver(model, state, scripted())
    drv.run(200)
    bus = state.buses[0]
    assert bus.mode == DWELL and bus.stop == 0 and bus.onboard == 0
    assert feasible(model, state) == (0,) and model.schedule_of(bus) is None
    assert state.queues[0] == 5 and not drv.of_kind(Boarded)


def test_buses_enter_service_at_their_first_trip(make_scenario, scripted, driver):
    model = PlantModel(make_scenario(timetable={"buses": 2}))
    assert model.service_start == [0, 292]  # headway 292.5 s, rounded
    exo = scripted()
    state = initial_state(model, exo)
    assert state.buses[1].mode == GARAGE
    drv = driver(model, state, exo)
    drv.run(292)
    assert state.t_s == 292 and state.buses[1].mode == DWELL and state.buses[1].arrival_s == 292
    assert feasible(model, state, 1) == (0,)


# --- a late bus serves its doors (SPEC's extension for real routes) --------------------------------


def test_a_late_bus_gets_its_scheduled_dwell_under_the_papers_rule(make_scenario, scripted, driver):
    """``max_late_dwell_s = 0`` is SPEC's paper rule: a late bus is forced out at t_arr + (d - a)."""
    model = PlantModel(make_scenario(operations={"max_late_dwell_s": 0}))
    state = blank_state(model, 330)
    state.queues[2] = 100
    put_dwelling(model, state, 2, arrival_s=330)  # due 290-320 s (dwell 30 s), 40 s late
    drv = driver(model, state, scripted())
    drv.run(40)
    assert departure_second(drv, 2) == 360  # t_arr + (d - a), although d has long passed


def test_a_late_bus_serves_its_doors_up_to_max_late_dwell(bellaire, scripted, driver):
    """Later than d + extra_dwell: it leaves once its doors are done, at the latest t_arr + max(d - a, 60 s)."""
    model = PlantModel(bellaire)
    assert bellaire.operations.max_late_dwell_s == 60
    state = blank_state(model, 330)
    state.queues[2] = 100
    put_dwelling(model, state, 2, arrival_s=330)  # due 290-320 s (dwell 30 s), 40 s late
    drv = driver(model, state, scripted())
    drv.run(70)
    assert departure_second(drv, 2) == 390  # 330 + max(30, 60)
    assert drv.of_kind(Departed)[0].left_behind == 70  # 30 boarded in 60 s at 0.5 a second


def test_a_late_bus_keeps_a_scheduled_dwell_longer_than_max_late_dwell(make_scenario, scripted, driver):
    model = PlantModel(make_scenario(operations={"max_late_dwell_s": 10}))
    state = blank_state(model, 330)
    state.queues[2] = 100
    put_dwelling(model, state, 2, arrival_s=330)
    drv = driver(model, state, scripted())
    drv.run(40)
    assert departure_second(drv, 2) == 360  # 330 + max(30, 10)


def test_a_late_bus_with_no_scheduled_dwell_boards_its_queue(make_scenario, scripted, driver, bellaire_data):
    """GTFS timetables often have d = a: a late bus still boards everyone waiting (issue 11)."""
    stops = bellaire_data["route"]["stops"]
    for stop in stops:
        stop["dwell_s"] = 0
    model = PlantModel(make_scenario(route={"stops": stops}))
    sched = model.timetable.scheduled(0, 0, 2)
    assert sched is not None and sched[0] == sched[1]
    t_arr = sched[1] + 15
    state = blank_state(model, t_arr)
    state.queues[2] = 5
    put_dwelling(model, state, 2, arrival_s=t_arr, onboard=4, to_alight=2)
    drv = driver(model, state, scripted())
    drv.run(20)
    # 2 off at t+1, t+3; 5 on at t+1, t+3, t+5, t+7, t+9: doors done from t + 10
    assert departure_second(drv, 2) == t_arr + 10
    assert state.buses[0].onboard == 7 and state.queues[2] == 0


def test_a_bus_arriving_in_the_second_d_plus_extra_dwell_is_late_and_serves_its_doors(
        make_scenario, scripted, driver, bellaire_data):
    """The late-bus rule starts at d + extra_dwell itself, with no second where a bus boards nobody.

    Before, a bus stopping in exactly that second was on time, forced out at
    max(d + extra_dwell, t_arr + (d - a)) = t_arr on a zero-dwell stop: it left without boarding,
    while one a second later served its doors (lookahead hit that second on AtB 2950's last stop).
    """
    stops = bellaire_data["route"]["stops"]
    for stop in stops:
        stop["dwell_s"] = 0
    for max_late, expected in ((60, 10), (0, 0)):  # 5 riders at 0.5 a second; the paper's rule: t_arr + 0
        model = PlantModel(make_scenario(route={"stops": stops}, operations={"max_late_dwell_s": max_late}))
        sched = model.timetable.scheduled(0, 0, 2)
        assert sched is not None and sched[0] == sched[1]
        t_arr = sched[1] + model.scenario.operations.extra_dwell_s
        state = blank_state(model, t_arr)
        state.queues[2] = 5
        put_dwelling(model, state, 2, arrival_s=t_arr)
        drv = driver(model, state, scripted())
        drv.run(20)
        assert departure_second(drv, 2) == t_arr + expected
        assert state.queues[2] == (0 if max_late else 5)


def test_a_late_bus_never_leaves_before_its_doors_are_done_or_the_limit(bellaire, scripted, driver):
    """Between d and the limit the late bus stays exactly while riders alight or wait (and it has room)."""
    model = PlantModel(bellaire)
    state = blank_state(model, 330)
    state.queues[2] = 8
    put_dwelling(model, state, 2, arrival_s=330)
    drv = driver(model, state, scripted())
    for _ in range(60):
        bus = state.buses[0]
        if bus.mode != DWELL:
            break
        done = bus.to_alight == 0 and (state.queues[2] == 0 or bus.onboard >= model.capacity)
        assert feasible(model, state) == ((1,) if done else (0,))
        drv.step(list(feasible(model, state)))
    assert departure_second(drv, 2) == 346  # 8 riders at 0.5 a second: the last boards at 345 s


def test_an_on_time_bus_is_unchanged_by_the_late_bus_rule(make_scenario, scripted, driver):
    """Arriving before d + extra_dwell the bus leaves at max(d + extra_dwell, t_arr + (d - a)) as before."""
    for max_late in (0, 60, 600):
        model = PlantModel(make_scenario(operations={"extra_dwell_s": 10, "max_late_dwell_s": max_late}))
        state = blank_state(model, 325)  # due 290-320 s: 5 s late, within extra_dwell
        state.queues[2] = 100
        put_dwelling(model, state, 2, arrival_s=325)
        drv = driver(model, state, scripted())
        drv.run(40)
        assert departure_second(drv, 2) == 355  # max(320 + 10, 325 + 30)


def _door_seconds_arriving_after_d(make_scenario, scripted, driver, stops, late_from_s, x_s, max_late_s=60):
    """Seconds a zero-dwell bus arriving x_s after d with 20 riders waiting dwells (extra dwell 60 s)."""
    operations = {"extra_dwell_s": 60, "late_from_s": late_from_s, "max_late_dwell_s": max_late_s}
    model = PlantModel(make_scenario(route={"stops": stops}, operations=operations))
    sched = model.timetable.scheduled(0, 0, 2)
    assert sched is not None and sched[0] == sched[1]
    t_arr = sched[1] + x_s
    state = blank_state(model, t_arr)
    state.queues[2] = 20
    put_dwelling(model, state, 2, arrival_s=t_arr)
    drv = driver(model, state, scripted())
    drv.run(100)
    return departure_second(drv, 2) - t_arr


def test_an_on_time_bus_late_in_its_extra_dwell_gets_only_the_rest_of_it_under_spec(
        make_scenario, scripted, driver, bellaire_data):
    """SPEC.md's rule (late_from_s unset): arriving x s after d (x < extra_dwell), forced out at d + extra_dwell.

    So the later it arrives inside the extra dwell the fewer seconds of doors it gets, down to one
    second at d + extra_dwell - 1, while a bus arriving a second later serves its doors for up to
    max_late_dwell_s (Cairns 110, docs/gtfs.md): the rule as SPEC.md states it, unchanged by default.
    """
    stops = bellaire_data["route"]["stops"]
    for stop in stops:
        stop["dwell_s"] = 0
    got = {x: _door_seconds_arriving_after_d(make_scenario, scripted, driver, stops, None, x) for x in (0, 30, 59, 60)}
    assert got == {0: 40, 30: 30, 59: 1, 60: 40}  # 20 riders at 0.5 a second take 40 s


def test_with_late_from_zero_a_bus_arriving_after_d_serves_its_doors(make_scenario, scripted, driver, bellaire_data):
    """operations.late_from_s = 0: every bus that arrives after d is late, so arriving later never costs doors."""
    stops = bellaire_data["route"]["stops"]
    for stop in stops:
        stop["dwell_s"] = 0
    got = {x: _door_seconds_arriving_after_d(make_scenario, scripted, driver, stops, 0, x) for x in (0, 30, 59, 60)}
    assert got == {0: 40, 30: 40, 59: 40, 60: 40}
    # a late bus's limit shorter than the extra dwell: never less than the on-time rule gave, nor than the limit
    got = {x: _door_seconds_arriving_after_d(make_scenario, scripted, driver, stops, 0, x, max_late_s=10)
           for x in (0, 30, 55, 59, 70)}
    assert got == {0: 40, 30: 30, 55: 10, 59: 10, 70: 10}


def test_late_from_is_at_most_the_extra_dwell(make_scenario):
    from safestop.errors import ScenarioError

    with pytest.raises(ScenarioError, match=r"`operations\.late_from_s` must be at most operations\.extra_dwell_s "
                                            r"\(10 s\), got 11 s") as info:
        make_scenario(operations={"extra_dwell_s": 10, "late_from_s": 11})
    assert "\n" not in str(info.value)
    assert make_scenario(operations={"extra_dwell_s": 10}).operations.late_from == 10
    assert make_scenario(operations={"extra_dwell_s": 10, "late_from_s": 0}).operations.late_from == 0


@pytest.mark.parametrize("mode", ["schedule", "headway"])
def test_a_late_bus_at_the_depot_serves_its_doors_in_either_mode(make_scenario, scripted, driver, bellaire_data,
                                                                  mode):
    """Issue 12: with no layover a late bus at the depot used to leave on arrival and board nobody.

    The depot dispatches by the timetable in both modes; its forced time for a late bus was
    t_arr + (d - a) = t_arr, so the bus left in the second after it arrived, before its first
    boarding. Under the late-bus rule it boards until its doors are done.
    """
    stops = bellaire_data["route"]["stops"]
    stops[0]["dwell_s"] = 0
    model = PlantModel(make_scenario(route={"stops": stops}, operations={"mode": mode}))
    sched = model.timetable.scheduled(0, 1, 0)
    assert sched is not None and sched[0] == sched[1]
    t_arr = sched[1] + 20
    state = blank_state(model, t_arr)
    state.queues[0] = 6
    put_dwelling(model, state, 0, arrival_s=t_arr, ordinal=1)
    drv = driver(model, state, scripted())
    drv.run(20)
    assert departure_second(drv, 0) == t_arr + 12  # six board at t+1, t+3, ..., t+11
    assert state.buses[0].onboard == 6 and state.queues[0] == 0
    old = PlantModel(make_scenario(route={"stops": stops}, operations={"mode": mode, "max_late_dwell_s": 0}))
    state = blank_state(old, t_arr)
    state.queues[0] = 6
    put_dwelling(old, state, 0, arrival_s=t_arr, ordinal=1)
    drv = driver(old, state, scripted())
    drv.run(3)
    assert departure_second(drv, 0) == t_arr and state.buses[0].onboard == 0  # the paper's rule: at once


def test_a_held_bus_boards_riders_who_arrive_while_it_is_held(make_scenario, scripted, driver):
    """Headway mode: a bus kept at a street stop boards whoever arrives meanwhile, until it leaves."""
    model = PlantModel(make_scenario(operations={"mode": "headway", "max_hold_s": 60}))
    state = blank_state(model, 150)
    put_dwelling(model, state, 1, arrival_s=150)
    drv = driver(model, state, scripted(arrivals={(1, 180): 3}))
    drv.run(40, lambda m, s: [0])  # the policy holds it
    assert [ev.t_s for ev in drv.of_kind(Boarded)] == [181, 183, 185]
    assert state.buses[0].onboard == 3


def test_a_late_bus_leaves_earlier_once_boarding_is_done(bellaire, scripted, driver):
    model = PlantModel(bellaire)
    state = blank_state(model, 330)
    state.queues[2] = 3
    put_dwelling(model, state, 2, arrival_s=330)
    drv = driver(model, state, scripted())
    drv.run(40)
    # boards at 331, 333 and 335 s; the queue is empty from 336 s, past d = 320 s
    assert departure_second(drv, 2) == 336


def test_a_late_bus_waits_for_alighting_riders_before_leaving_early(bellaire, scripted, driver):
    model = PlantModel(bellaire)
    state = blank_state(model, 330)
    put_dwelling(model, state, 2, arrival_s=330, onboard=6, to_alight=4)
    drv = driver(model, state, scripted())
    drv.run(40)
    # four riders off at 0.5 a second: at 331, 333, 335, 337 s; then nobody waits
    assert departure_second(drv, 2) == 338


def test_the_forced_departure_comes_in_any_case(make_scenario, scripted, driver):
    """SPEC: the bus departs 'in any case at max(d + extra_dwell, t_arr + (d - a))', riders still aboard."""
    model = PlantModel(make_scenario(boarding={"alight_rate_pps": 0.1}))
    state = blank_state(model, 150)
    put_dwelling(model, state, 1, arrival_s=150, onboard=10, to_alight=5)
    drv = driver(model, state, scripted())
    drv.run(30)
    assert departure_second(drv, 1) == 170
    bus = state.buses[0]
    assert bus.onboard == 8 and bus.to_alight == 0  # two got off in 20 s; three ride on


# --- alighting draws --------------------------------------------------------------------------------


@pytest.mark.parametrize(("onboard", "draw", "expected"), [(2, 5, 2), (0, 3, 0), (9, 4, 4)])
def test_alighting_draws_are_capped_by_riders_on_board(bellaire, scripted, onboard, draw, expected):
    model = PlantModel(bellaire)
    exo = scripted(alighting={(0, 3): draw})
    state = blank_state(model, 150)
    bus = put_moving(model, state, 1, distance_m=-1.0, level=1, onboard=onboard)
    bus.visits = 3
    advance(model, state, [0], exo)
    assert exo.alighting_calls == [(0, 3)]
    assert bus.visits == 4
    assert bus.to_alight + (onboard - bus.onboard) == expected  # drawn, some may be off already



def test_the_alighting_rule_is_the_papers_draw_or_binomial_of_the_riders_on_board():
    paper = AlightingConfig().distribution()
    assert rules.alighting_distribution(7, None, paper) is paper
    binom = rules.alighting_distribution(10, 0.3, paper)
    assert binom.values.tolist() == list(range(11)) and binom.mean == pytest.approx(3.0)
    assert binom.probs[0] == pytest.approx(0.7 ** 10)
    assert rules.alighting_distribution(6, 1.0, paper).values.tolist() == [6]
    assert rules.alighting_distribution(6, 0.0, paper).values.tolist() == [0]
    assert rules.alighting_distribution(0, 0.5, paper).values.tolist() == [0]
    assert rules.expected_alighting(8.0, None, paper.mean) == paper.mean
    assert rules.expected_alighting(8.0, 0.25, paper.mean) == 2.0
    # the cap and the depot stay riders_at_arrival's
    assert rules.riders_at_arrival(1, 2, rules.expected_alighting(2.0, None, paper.mean)) == (2, min(2, paper.mean))


def test_with_alighting_shares_the_plant_draws_the_rules_distribution_from_the_visits_uniform(make_scenario, scripted):
    sc = make_scenario(alighting={"share": [1.0, 0.5, 0.25, 0.0]})
    model = PlantModel(sc)
    seen: list[tuple[int, int, list[int], list[float]]] = []
    exo = scripted(alighting={(0, 3): 2})
    draw = exo.alighting

    def recording(bus: int, visit: int, dist=None) -> int:
        seen.append((bus, visit, dist.values.tolist(), dist.probs.tolist()))
        return draw(bus, visit, dist)

    exo.alighting = recording
    state = blank_state(model, 150)
    bus = put_moving(model, state, 2, distance_m=-1.0, level=1, onboard=9)
    bus.visits = 3
    advance(model, state, [0], exo)
    expected = rules.alighting_distribution(9, 0.25, sc.alighting.distribution())
    assert seen == [(0, 3, expected.values.tolist(), expected.probs.tolist())]
    assert bus.to_alight + (9 - bus.onboard) == 2
    # the seeded process: the visit's uniform through that distribution, whatever the load
    real = ExogenousProcess(sc, 5)
    u_draws = [real.alighting(0, v, model.alighting_distribution(2, 9)) for v in range(20)]
    again = ExogenousProcess(sc, 5)
    assert u_draws == [again.alighting(0, v, model.alighting_distribution(2, 9)) for v in range(20)]
    assert all(0 <= a <= 9 for a in u_draws) and len(set(u_draws)) > 1

# --- passenger arrivals ------------------------------------------------------------------------------


@pytest.mark.parametrize("period_s", [60, 45])
def test_arrivals_every_period_at_every_stop_including_the_depot(make_scenario, scripted, driver, period_s):
    model = PlantModel(make_scenario(demand={"period_s": period_s}))
    exo = scripted(arrivals={(m, t): 1 + m for m in range(4) for t in range(0, 400, period_s)})
    state = initial_state(model, exo)
    drv = driver(model, state, exo)
    drv.run(130)
    batches = [t for t in range(0, 131, period_s)]
    assert exo.arrival_calls == [(m, t) for t in batches for m in range(4)]
    arrived = {m: sum(ev.n for ev in drv.of_kind(PassengersArrived) if ev.stop == m) for m in range(4)}
    assert arrived == {m: (1 + m) * (len(batches) - 1) for m in range(4)}  # t = 0 is the initial state's


def test_the_seeded_process_draws_only_at_batch_times(bellaire):
    exo = ExogenousProcess(bellaire, seed=3)
    for m in range(4):
        for t in range(0, 200):
            n = exo.arrivals(m, t)
            if t % 60:
                assert n == 0
            else:
                assert 1 <= n <= 5  # the paper's G takes values 1..5


# --- cost -------------------------------------------------------------------------------------------


HAND_WEIGHTS = {"a1": 1.0, "a2": 0.1, "a3": 0.05}


def test_cost_of_one_second_by_hand(make_scenario, scripted):
    model, exo = PlantModel(make_scenario(cost=HAND_WEIGHTS)), scripted()
    # ud = [1, U - lam] = [1, 1.5]
    state = blank_state(model, 200)
    state.queues[:] = [2, 3, 0, 4]
    put_moving(model, state, 2, distance_m=0.0, level=3)
    state.buses[0].position_m = 700.0
    # pd(200): 30 s into the 120 s run from stop 1 (600 m, left at 170 s) to stop 2 (1200 m) = 750 m
    assert model.desired_position(0, 200) == 750.0
    assert model.step_cost(state, [3]) == pytest.approx(9 + 0.1 * 50 + 0.05 * ((1.5 - 1) ** 2 + (1.5 - 1.5) ** 2))
    assert model.step_cost(state, [2]) == pytest.approx(9 + 5 + 0.05 * (0 + 0.5**2))
    assert model.step_cost(state, [4]) == pytest.approx(9 + 5 + 0.05 * (1 + 0.5**2))
    assert advance(model, state, [2], exo) == pytest.approx(14.0125)


def test_cost_of_dwelling_buses_by_hand(make_scenario, scripted):
    model, exo = PlantModel(make_scenario(timetable={"buses": 2}, cost=HAND_WEIGHTS)), scripted()
    state = blank_state(model, 100)
    state.queues[:] = [1, 1, 1, 1]
    put_dwelling(model, state, 1, arrival_s=95, bus=0)  # pd(100) = 600 * 70/120 = 350; 250 m ahead
    put_dwelling(model, state, 0, arrival_s=0, bus=1)  # at the depot: no speed term (d = 0)
    state.buses[1].position_m = 0.0
    assert model.desired_position(0, 100) == 350.0 and model.desired_position(1, 100) == 0.0
    expected = 4 + 0.1 * (350 - 600) + 0.05 * ((0 - 1) ** 2 + (0 - 1.5) ** 2) + 0.1 * 0
    assert model.step_cost(state, [0, 0]) == pytest.approx(expected)
    state.buses[1].mode = GARAGE  # a bus not in service costs nothing
    assert model.step_cost(state, [0, 0]) == pytest.approx(expected)
    assert advance(model, state, [0, 0], exo) == pytest.approx(expected)


# --- the pure transition -------------------------------------------------------------------------------


def test_transition_is_pure_and_matches_advance(bellaire):
    model = PlantModel(bellaire)
    exo = ExogenousProcess(bellaire, seed=11)
    policy = TimetablePolicy()
    policy.reset(model)
    live = initial_state(model, exo)
    for _ in range(700):
        levels = policy.decide(live)
        before = live.key()
        nxt, cost = transition(model, live, levels, exo)
        assert live.key() == before
        assert advance(model, live, levels, exo) == cost
        assert live.key() == nxt.key()


# --- per-segment speeds (SPEC.md, "Extensions for real routes: Segment speeds") ----------------------

SEGMENT_SPEEDS = [4.0, 8.0, 2.0, 5.0]  # c_s of depot->1, 1->2, 2->3, 3->depot (600 m each)


def segment_scenario(make_scenario, **traffic: object):
    """bellaire with its own speed at level 1 on each segment (and ``traffic`` changes)."""
    return make_scenario(route={"segment_speeds_mps": SEGMENT_SPEEDS}, traffic={"factor_mps": 5.0, **traffic})


def test_each_segment_moves_at_its_own_speed(make_scenario, scripted, driver):
    model = PlantModel(segment_scenario(make_scenario))
    exo = scripted()
    d = driver(model, initial_state(model, exo), exo)
    d.run_until(lambda s: s.buses[0].mode == MOVE)  # departs the depot onto segment 0 at lam
    bus = d.state.buses[0]
    assert bus.position_m == 0.5 * 4.0 and bus.traffic_mps == 4.0
    seen: dict[int, set[float]] = {}
    for _ in range(700):
        before, segment = bus.position_m, (bus.stop - 1) % model.n_stops
        moving = bus.mode == MOVE
        d.run(1, driver.highest)
        if moving and bus.mode == MOVE:
            # u * c_s * f metres a second, f = 1 for a fixed factor
            seen.setdefault(segment, set()).add((bus.position_m - before) / (bus.level * model.lam))
    assert seen == {m: {c} for m, c in enumerate(SEGMENT_SPEEDS)}


def test_braking_uses_the_step_of_the_segment_the_bus_is_on(make_scenario, scripted):
    model, exo = PlantModel(segment_scenario(make_scenario)), scripted()
    state = blank_state(model, 200)
    # On segment 1 (c_s = 8 m/s, a level step 4 m a second): braking from index 4 covers
    # 4 * (4 + 3 + 2) = 36 m before the bus moves at lam.
    put_moving(model, state, 2, distance_m=36.5, level=3, traffic_mps=8.0)
    assert feasible(model, state) == (2, 3, 4)
    put_moving(model, state, 2, distance_m=36.0, level=3, traffic_mps=8.0)
    assert feasible(model, state) == (2, 3)
    assert_refused(model, state, [4], exo)
    # On segment 2 (c_s = 2 m/s, 1 m a step) the same bus may go to index 4 from 9.5 m out.
    put_moving(model, state, 3, distance_m=9.5, level=3, traffic_mps=2.0)
    assert feasible(model, state) == (2, 3, 4)


def test_the_step_switches_when_the_bus_departs_onto_the_next_segment(make_scenario, scripted):
    model, exo = PlantModel(segment_scenario(make_scenario)), scripted()
    sched = model.timetable.scheduled(0, 0, 2)
    assert sched is not None
    state = blank_state(model, sched[1])
    bus = put_dwelling(model, state, 2, arrival_s=sched[0], traffic_mps=8.0)  # came by segment 1
    bus.traffic_draw_mps = 5.0
    start = bus.position_m
    advance(model, state, [1], exo)
    assert bus.mode == MOVE and bus.stop == 3 and bus.traffic_mps == 2.0
    assert bus.position_m == start + 0.5 * 2.0
    advance(model, state, [2], exo)
    assert bus.position_m == start + 0.5 * 2.0 + 1.0 * 2.0


def test_the_traffic_draw_is_a_relative_factor_on_every_segment(make_scenario, scripted, driver):
    sc = segment_scenario(make_scenario, distribution="lognormal", cv=0.2, min_mps=2.0, max_mps=7.0)
    model = PlantModel(sc)
    exo = scripted(traffic={(0, 0): 6.0})  # trip 0 draws 6 m/s against factor_mps 5: f = 1.2
    d = driver(model, initial_state(model, exo), exo)
    bus = d.state.buses[0]
    assert bus.traffic_draw_mps == 6.0
    steps: dict[int, float] = {}
    while bus.ordinal == 0:
        moving, before, segment = bus.mode == MOVE, bus.position_m, (bus.stop - 1) % model.n_stops
        d.run(1)
        if moving and bus.mode == MOVE:
            steps[segment] = (bus.position_m - before) / (bus.level * model.lam)
    assert steps == {m: pytest.approx(c * 1.2, rel=1e-12) for m, c in enumerate(SEGMENT_SPEEDS)}
    # the next trip's draw is the seeded stream's (5 m/s here): f = 1, and c_s exactly
    assert exo.traffic_calls == [(0, 0), (0, 1)]
    assert bus.traffic_draw_mps == 5.0


def test_segment_speeds_set_the_frequency_timetables_running_times(make_scenario):
    sc = segment_scenario(make_scenario)
    assert sc.run_times == [150, 75, 300, 120]  # 600 m / c_s
    explicit = make_scenario(route={"segment_speeds_mps": SEGMENT_SPEEDS}, timetable={"run_times_s": [100] * 4})
    assert explicit.run_times == [100] * 4  # explicit running times are kept


@pytest.mark.parametrize("speeds, message", [
    ([4.0, 8.0, 2.0], r"`route\.segment_speeds_mps` must have 4 entries"),
    ([4.0, float("nan"), 2.0, 5.0], r"`route\.segment_speeds_mps\[1\]` must be a finite number, got nan"),
    ([4.0, 8.0, float("inf"), 5.0], r"`route\.segment_speeds_mps\[2\]` must be a finite number, got inf"),
    ([4.0, 8.0, 2.0, -1.0], r"`route\.segment_speeds_mps\[3\]` must be greater than 0, got -1"),
    ([4.0, 30.0, 2.0, 5.0], r"`route\.segment_speeds_mps\[1\]` times `speed\.level_step`.*must fit in a stop zone"),
])
def test_segment_speeds_are_validated(make_scenario, speeds, message):
    from safestop.errors import ScenarioError

    with pytest.raises(ScenarioError, match=message) as info:
        make_scenario(route={"segment_speeds_mps": speeds})
    assert "\n" not in str(info.value)


@settings(max_examples=300, deadline=None)
@given(sched_arrival_s=st.integers(0, 200), dwell_s=st.integers(0, 40), extra_dwell_s=st.integers(0, 20),
       arrival_s=st.integers(0, 300), timetable_rule=st.booleans(), max_hold_s=st.integers(0, 30),
       max_late_dwell_s=st.integers(0, 60), to_alight=st.sampled_from([0.0, 2.0]), done=st.booleans(),
       late_from=st.one_of(st.none(), st.integers(0, 20)))
def test_the_arrival_key_gives_the_arrivals_departure_option_at_every_second(
        sched_arrival_s: int, dwell_s: int, extra_dwell_s: int, arrival_s: int, timetable_rule: bool,
        max_hold_s: int, max_late_dwell_s: int, to_alight: float, done: bool, late_from: int | None) -> None:
    """The exact programs key a dwelling node by rules.arrival_key_s: it must change no departure option.

    ``late_from`` None is SPEC.md's rule (late from ``d + extra_dwell``), else ``operations.late_from_s``
    (at most ``extra_dwell_s``).
    """
    d = sched_arrival_s + dwell_s
    late_from_s = extra_dwell_s if late_from is None else min(late_from, extra_dwell_s)
    key = rules.arrival_key_s(arrival_s, sched_arrival_s, d, extra_dwell_s, timetable_rule, late_from_s)
    assert key >= arrival_s  # the latest of the arrivals it stands for, or the arrival itself
    for t in range(arrival_s, d + extra_dwell_s + max(dwell_s, max_late_dwell_s) + max_hold_s + 5):
        options = [rules.departure_option(t, a, sched_arrival_s, d, to_alight, done, timetable_rule, extra_dwell_s,
                                          max_hold_s, max_late_dwell_s, late_from_s) for a in (arrival_s, key)]
        assert options[0] == options[1], (t, arrival_s, key)
