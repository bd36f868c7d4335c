"""Holding strategies: each rule against a hand-worked example, bunching, and the plant's invariants."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from safestop.errors import ConfigError, FieldError
from safestop.model.builtin import builtin_scenario, corridor_scenario
from safestop.model.plant import DWELL, GARAGE, MOVE, BusState, PlantModel, PlantState
from safestop.model.scenario import Scenario
from safestop.policies import POLICIES, has_param, make_policy
from safestop.policies.holding import (
    ForwardHeadwayPolicy,
    NoControlPolicy,
    ScheduleHoldingPolicy,
    SelfCoordinatingPolicy,
    TwoWayPolicy,
    predicted_arrival_s,
    scenario_for,
)
from safestop.policies.lookahead_headway import HeadwayLookaheadPolicy
from safestop.sim.measure_window import measured_trips
from safestop.sim.results import RunResult
from safestop.sim.simulator import BuiltinPlant, simulate

# bellaire-4bus: H = 146.25 s; bus h's first trip leaves the depot at round(h H) + 30 s and is due
# at stop 1 (600 m, dwell 20 s) 150 s after its start, at stop 2 (1200 m, dwell 30 s) 290 s after.
H = 146.25


@pytest.fixture(scope="module")
def model() -> PlantModel:
    return PlantModel(scenario_for(builtin_scenario("bellaire-4bus"), NoControlPolicy()))


def bus_state(index: int, mode: int, *, stop: int = 0, position_m: float = 0.0, level: int = 0,
              arrival_s: int = 0, ordinal: int = 0, traffic_mps: float = 5.0, onboard: int = 0) -> BusState:
    bus = BusState(index)
    bus.mode, bus.stop, bus.position_m, bus.level = mode, stop, position_m, level
    bus.arrival_s, bus.ordinal, bus.traffic_mps, bus.onboard = arrival_s, ordinal, traffic_mps, onboard
    return bus


def state_at(t_s: int, buses: list[BusState], queues: tuple[int, ...] = (0, 0, 0, 0)) -> PlantState:
    return PlantState(t_s, buses, list(queues))


def garage(index: int) -> BusState:
    return bus_state(index, GARAGE)


def at_stop1(index: int, arrival_s: int) -> BusState:
    return bus_state(index, DWELL, stop=1, position_m=597.0, arrival_s=arrival_s)


def leaving_stop1(index: int) -> BusState:
    return bus_state(index, MOVE, stop=2, position_m=600.0, level=1)


def observe_departure_from_stop1(policy: NoControlPolicy, t_s: int) -> None:
    """Show the policy bus 0 dwelling at stop 1 at ``t_s`` (arrived 5 s before) and gone the second after."""
    policy.decide(state_at(t_s, [at_stop1(0, t_s - 5), garage(1), garage(2), garage(3)], (0, 3, 0, 0)))
    policy.decide(state_at(t_s + 1, [leaving_stop1(0), garage(1), garage(2), garage(3)]))


# --- hand-worked examples -------------------------------------------------------------------
def test_forward_headway_holds_by_the_gap_between_arrivals(model: PlantModel) -> None:
    policy = ForwardHeadwayPolicy(gain=0.5, slack_s=20)
    policy.reset(model)
    observe_departure_from_stop1(policy, 300)  # bus 0 arrived at stop 1 at 295 s and left at 300 s
    # Bus 1 arrived at 395 s, ready at 400 s: forward headway 395 - 295 = 100 s,
    # D = 20 + 0.5 (146.25 - 100) = 43.125 s (how long bus 0 dwelled or was held does not enter).
    buses = [leaving_stop1(0), at_stop1(1, 395), garage(2), garage(3)]
    assert policy.decide(state_at(400, buses))[1] == 0
    assert policy.holds[-1] == (1, 1, 400, pytest.approx(43.125))
    assert policy.decide(state_at(443, buses))[1] == 0  # 443 < 400 + 43.125
    assert policy.decide(state_at(444, buses))[1] == 1


def test_forward_headway_does_not_hold_a_late_bus(model: PlantModel) -> None:
    policy = ForwardHeadwayPolicy(gain=0.5, slack_s=20)
    policy.reset(model)
    observe_departure_from_stop1(policy, 300)
    # Forward headway 545 - 295 = 250 s: 20 + 0.5 (146.25 - 250) < 0, so no hold; it leaves when ready.
    assert policy.decide(state_at(550, [leaving_stop1(0), at_stop1(1, 545), garage(2), garage(3)]))[1] == 1
    assert policy.holds[-1][3] == 0.0


def test_forward_headway_first_bus_holds_the_slack(model: PlantModel) -> None:
    policy = ForwardHeadwayPolicy(gain=0.8, slack_s=12, target_headway_s=100)
    policy.reset(model)
    policy.decide(state_at(160, [at_stop1(0, 155), garage(1), garage(2), garage(3)]))
    assert policy.holds == [(0, 1, 160, 12.0)]  # no previous departure: h = H, D = slack
    assert policy.describe()["target_headway_s"] == 100


def test_a_hold_waits_for_boarding_and_starts_when_ready(model: PlantModel) -> None:
    policy = ForwardHeadwayPolicy(gain=0.5, slack_s=20)
    policy.reset(model)
    # Bus 0 at stop 1 with 3 waiting: not ready, so no hold is computed and it stays.
    assert policy.decide(state_at(160, [at_stop1(0, 155), garage(1), garage(2), garage(3)], (0, 3, 0, 0)))[0] == 0
    assert policy.holds == []
    # The hold is computed at the first ready second.
    policy.decide(state_at(166, [at_stop1(0, 155), garage(1), garage(2), garage(3)]))
    assert policy.holds == [(0, 1, 166, 20.0)]
    # Riders arriving during the hold are boarded: at the release time it waits until they are on.
    assert policy.decide(state_at(186, [at_stop1(0, 155), garage(1), garage(2), garage(3)], (0, 2, 0, 0)))[0] == 0
    assert policy.decide(state_at(188, [at_stop1(0, 155), garage(1), garage(2), garage(3)]))[0] == 1


def follower_setting(bus0_departed_s: int) -> tuple[list[BusState], int]:
    """Bus 1 ready at stop 1 at 400 s; bus 2 behind it 400 m before stop 1's zone at 5 m/s (80 s)."""
    buses = [bus_state(0, MOVE, stop=2, position_m=900.0, level=2), at_stop1(1, 395),
             bus_state(2, MOVE, stop=1, position_m=195.0, level=2), garage(3)]
    return buses, bus0_departed_s


def test_two_way_splits_the_difference_of_backward_and_forward_headways(model: PlantModel) -> None:
    policy = TwoWayPolicy(gain=0.5, slack_s=10)
    policy.reset(model)
    observe_departure_from_stop1(policy, 340)  # bus 0 arrived at 335 s: forward headway 395 - 335 = 60 s
    buses, _ = follower_setting(340)
    assert policy.backward_headway_s(state_at(400, buses), buses[1]) == pytest.approx(80.0)  # from now
    # backward headway between arrivals: bus 2 due at 480 s, bus 1 arrived at 395 s: 85 s
    assert policy.backward_headway_s(state_at(400, buses), buses[1], since_s=395.0) == pytest.approx(85.0)
    policy.decide(state_at(400, buses))
    # D = 10 + 0.5 (85 - 60) = 22.5 s
    assert policy.holds[-1] == (1, 1, 400, pytest.approx(22.5))


def test_two_way_does_not_hold_when_the_follower_is_closer(model: PlantModel) -> None:
    policy = TwoWayPolicy(gain=0.5, slack_s=10)
    policy.reset(model)
    observe_departure_from_stop1(policy, 290)  # forward 395 - 285 = 110 s, backward 85 s: 10 + 0.5 (-25) < 0
    buses, _ = follower_setting(290)
    assert policy.decide(state_at(400, buses))[1] == 1
    assert policy.holds[-1][3] == 0.0


def test_self_coordinating_holds_a_share_of_the_backward_headway(model: PlantModel) -> None:
    policy = SelfCoordinatingPolicy(gain=0.3)
    policy.reset(model)
    buses, _ = follower_setting(300)
    policy.decide(state_at(400, buses))
    assert policy.holds[-1] == (1, 1, 400, pytest.approx(0.3 * 80.0))  # D = 0.3 * 80 s = 24 s


def test_a_bunched_follower_already_at_the_stop_means_no_hold(model: PlantModel) -> None:
    policy = SelfCoordinatingPolicy(gain=0.5)
    policy.reset(model)
    buses = [bus_state(0, MOVE, stop=2, position_m=900.0, level=2), at_stop1(1, 395), at_stop1(2, 398), garage(3)]
    policy.decide(state_at(400, buses))
    # Bus 2 arrived after bus 1: it is the follower, at the stop already (backward headway < 0).
    assert policy.holds[0] == (1, 1, 400, 0.0)
    # For bus 2, bus 1 is ahead; its follower is bus 3, due at stop 1 at 589 s: D = 0.5 (589 - 400)
    assert policy.holds[1] == (2, 1, 400, pytest.approx(94.5))


def test_predicted_arrival_walks_the_route(model: PlantModel) -> None:
    moving = bus_state(0, MOVE, stop=2, position_m=700.0, level=2, traffic_mps=4.0)
    st0 = state_at(1000, [moving, garage(1), garage(2), garage(3)])
    # zone of stop 2 starts at 1195 m: 495 m at 4 m/s
    assert predicted_arrival_s(model, st0, moving, 2, 1.0) == pytest.approx(1123.75)
    # + 30 s dwell at stop 2 + 600 m at 4 m/s
    assert predicted_arrival_s(model, st0, moving, 3, 1.0) == pytest.approx(1303.75)
    # + 25 s at stop 3, 600 m to the depot (1478.75), layover to max(615, 1508.75), 600 m to stop 1
    assert predicted_arrival_s(model, st0, moving, 1, 1.0) == pytest.approx(1658.75)
    # a faster cruise level shortens the runs
    assert predicted_arrival_s(model, st0, moving, 2, 2.0) == pytest.approx(1000 + 495 / 8)
    dwelling = at_stop1(1, 390)
    assert predicted_arrival_s(model, st0, dwelling, 1, 1.0) == 390.0
    # a bus not yet in service is due at its first trip's scheduled arrival
    assert predicted_arrival_s(model, st0, garage(3), 1, 1.0) == 589.0


def test_predicted_arrival_is_none_for_a_parked_bus(model: PlantModel) -> None:
    last = len(model.timetable.bus_trips[0])
    parked = bus_state(0, DWELL, stop=0, position_m=last * 2400.0, ordinal=last, arrival_s=4000)
    assert predicted_arrival_s(model, state_at(4100, [parked, garage(1), garage(2), garage(3)]), parked, 1, 1.0) is None


def test_no_control_cruises_at_the_nominal_level_and_leaves_when_boarding_is_done(model: PlantModel) -> None:
    policy = NoControlPolicy()
    policy.reset(model)
    moving = [bus_state(0, MOVE, stop=2, position_m=700.0, level=1), bus_state(1, MOVE, stop=2, position_m=700.0,
                                                                                level=3)]
    assert policy.decide(state_at(100, [*moving, garage(2), garage(3)]))[:2] == [2, 2]  # u = 1 is index 2
    faster = NoControlPolicy(cruise_level=1.5)
    faster.reset(model)
    assert faster.decide(state_at(100, [*moving, garage(2), garage(3)]))[:2] == [2, 3]
    # dwelled past its scheduled dwell (20 s) with riders still boarding: the rules let it go, it stays
    assert policy.decide(state_at(200, [at_stop1(0, 170), garage(1), garage(2), garage(3)], (0, 2, 0, 0)))[0] == 0
    assert policy.decide(state_at(200, [at_stop1(0, 170), garage(1), garage(2), garage(3)]))[0] == 1


def test_control_stops_limit_where_the_rule_holds(model: PlantModel) -> None:
    policy = ForwardHeadwayPolicy(slack_s=30, control_stops="2+3")
    policy.reset(model)
    assert policy.control_stops == (2, 3)
    assert policy.decide(state_at(160, [at_stop1(0, 155), garage(1), garage(2), garage(3)]))[0] == 1
    assert policy.holds == []
    listed = TwoWayPolicy(control_stops=[3, 1, 3])
    listed.reset(model)
    assert listed.control_stops == (1, 3)


def test_forward_headway_at_ready_measures_between_ready_seconds(model: PlantModel) -> None:
    policy = ForwardHeadwayPolicy(gain=0.4, slack_s=30, measure_at="ready")
    policy.reset(model)
    # bus 0 ready at stop 1 at 300 s (arrived 290 s): no bus before it, h = H, D = slack
    policy.decide(state_at(300, [at_stop1(0, 290), garage(1), garage(2), garage(3)]))
    assert policy.holds == [(0, 1, 300, 30.0)]
    policy.decide(state_at(331, [leaving_stop1(0), garage(1), garage(2), garage(3)]))
    # bus 1 arrived 380 s, ready at 420 s: h = 420 - 300 = 120 s (bus 0's 30 s hold does not enter)
    policy.decide(state_at(420, [leaving_stop1(0), at_stop1(1, 380), garage(2), garage(3)]))
    assert policy.holds[-1] == (1, 1, 420, pytest.approx(30 + 0.4 * (146.25 - 120)))


@pytest.mark.parametrize("measure_at", ["arrival", "ready"])
def test_two_buses_ready_in_the_same_second_get_different_holds(model: PlantModel, measure_at: str) -> None:
    policy = ForwardHeadwayPolicy(gain=0.5, slack_s=20, measure_at=measure_at)
    policy.reset(model)
    # buses 1 and 2 arrived at 395 s and 398 s; the queue empties and both are ready at 400 s
    buses = [garage(0), at_stop1(1, 395), at_stop1(2, 398), garage(3)]
    policy.decide(state_at(400, buses))
    first, second = policy.holds
    assert first == (1, 1, 400, 20.0)  # the leader: nobody before it, h = H
    gap = 3.0 if measure_at == "arrival" else 0.0  # the follower's forward headway
    assert second == (2, 1, 400, pytest.approx(20 + 0.5 * (146.25 - gap)))
    assert second[3] > first[3] + 60  # so the two split


def test_buses_ready_together_leave_apart_on_a_run() -> None:
    """On bellaire-peak, forward-headway never releases two buses from a street stop in the same second."""
    for measure_at in ("arrival", "ready"):
        for seed in (0, 1):
            policy = ForwardHeadwayPolicy(measure_at=measure_at)
            sc = scenario_for(builtin_scenario("bellaire-peak"), policy)
            deps = simulate(policy, BuiltinPlant(sc), seed=seed, record_timing=False).tables["departures"].dropna(
                subset=["departure_s"])
            street = deps[deps["stop"] != 0]
            together = street.duplicated(subset=["stop", "departure_s"], keep=False)
            ready = pd.DataFrame(policy.holds, columns=["bus", "stop", "ready_s", "hold_s"])
            pairs = ready.duplicated(subset=["stop", "ready_s"], keep=False)
            assert not together.any(), (measure_at, seed)
            if pairs.any():  # buses ready in the same second got different holds
                assert ready[pairs].groupby(["stop", "ready_s"])["hold_s"].nunique().min() > 1


# --- the forward headway's corner cases (issue 23) ----------------------------------------------
def quiet_corridor_model(policy: NoControlPolicy, stops: int = 4) -> PlantModel:
    """A short corridor without link or boarding noise, as ``policy`` runs it (its virtual bus holds)."""
    return PlantModel(scenario_for(corridor_scenario(stops=stops, hours=1.0, noise=False), policy))


def corridor_bus(index: int, stop: int, arrival_s: int, mode: int = DWELL) -> BusState:
    return bus_state(index, mode, stop=stop, position_m=1000.0 * stop - 5.0, arrival_s=arrival_s, traffic_mps=20.0)


def corridor_state(t_s: int, model: PlantModel, placed: dict[int, BusState]) -> PlantState:
    """Buses ``placed`` where given, the others of the corridor still in the garage."""
    buses = [placed.get(h, garage(h)) for h in range(model.n_buses)]
    return PlantState(t_s, buses, [0] * model.n_stops)


def test_the_first_bus_at_a_stop_measures_from_the_virtual_bus() -> None:
    """With a virtual-bus start, trip 0 measures its forward headway from the virtual bus, not from H."""
    policy = ForwardHeadwayPolicy(gain=0.4, slack_s=30, measure_at="ready")
    model = quiet_corridor_model(policy)
    assert model.scenario.startup.virtual_hold_s == 30  # the policy's slack, set by adapt_scenario
    policy.reset(model)
    dep = model.timetable.departure_s[0]  # trip 0 runs on bus 0
    # the virtual bus is ready at stop 2 one headway before trip 0's departure, having held 30 s at stop 1
    virtual_ready = float(dep[2]) - 300 + 30
    late = int(dep[2]) + 30 + 50  # trip 0 is ready there 50 s after its virtual schedule
    policy.decide(corridor_state(late, model, {0: corridor_bus(0, 2, late - 40)}))
    assert policy.holds == [(0, 2, late, pytest.approx(30 + 0.4 * (300 - (late - virtual_ready))))]
    assert policy.holds[0][3] == pytest.approx(10.0)  # a late first bus is held less than the slack


def test_the_first_bus_without_a_virtual_bus_takes_the_target(model: PlantModel) -> None:
    """Without a virtual-bus start (bellaire-4bus starts from 0 s) the first bus takes h = H: D = slack."""
    policy = ForwardHeadwayPolicy(gain=0.8, slack_s=12)
    policy.reset(model)
    policy.decide(state_at(200, [at_stop1(0, 195), garage(1), garage(2), garage(3)]))
    assert policy.holds == [(0, 1, 200, 12.0)]


def test_four_buses_ready_in_one_second_leave_spaced() -> None:
    """Each of four buses ready together measures from the one before it, moved by that one's extra hold."""
    policy = ForwardHeadwayPolicy(gain=0.8, slack_s=30, measure_at="ready")
    model = quiet_corridor_model(policy)
    policy.reset(model)
    # bus 0 ready at stop 1 at 1000 s; buses 1-4 arrive together at 1590 s and are ready at 1600 s
    policy.decide(corridor_state(1000, model, {0: corridor_bus(0, 1, 990)}))
    placed = {h: corridor_bus(h, 1, 1590) for h in (1, 2, 3, 4)}
    placed[0] = corridor_bus(0, 3, 0, mode=MOVE)
    policy.decide(corridor_state(1600, model, placed))
    holds = [d for _, _, _, d in policy.holds[1:]]
    d1 = max(0.0, 30 + 0.8 * (300 - 600))  # 600 s behind bus 0: no hold
    d2 = 30 + 0.8 * 300  # tied with bus 1: h = 0
    d3 = 30 + 0.8 * (300 + (d2 - d1))  # bus 2's event moved by its hold above bus 1's
    d4 = 30 + 0.8 * (300 + (d3 - d1))
    assert holds == pytest.approx([d1, d2, d3, d4])
    assert len(set(holds)) == 4 and holds == sorted(holds)  # four different release seconds


@pytest.mark.parametrize("measure_at", ["arrival", "ready"])
def test_two_tied_buses_split_as_before(model: PlantModel, measure_at: str) -> None:
    """Of two buses tied, the second is held gain * H more than with a gap: the rule of issue 12 unchanged."""
    policy = ForwardHeadwayPolicy(gain=0.5, slack_s=20, measure_at=measure_at)
    policy.reset(model)
    policy.decide(state_at(400, [garage(0), at_stop1(1, 395), at_stop1(2, 395), garage(3)]))
    assert [d for *_, d in policy.holds] == pytest.approx([20.0, 20 + 0.5 * 146.25])


def test_a_leader_that_left_the_corridor_still_counts() -> None:
    """Bus 1's leader has parked after its trip: the forward headway still runs from its event at the stop."""
    policy = ForwardHeadwayPolicy(gain=0.4, slack_s=30, measure_at="ready")
    model = quiet_corridor_model(policy)
    policy.reset(model)
    policy.decide(corridor_state(500, model, {0: corridor_bus(0, 3, 480)}))
    parked = bus_state(0, DWELL, stop=0, position_m=5000.0, arrival_s=700, ordinal=1)
    assert model.schedule_of(parked) is None  # bus 0 has no trip left: off the route
    policy.decide(corridor_state(760, model, {0: parked, 1: corridor_bus(1, 3, 740), 2: corridor_bus(2, 1, 700)}))
    assert policy.holds[-1] == (1, 3, 760, pytest.approx(30 + 0.4 * (300 - 260)))


def test_only_between_buses_skips_a_bus_without_a_leader_or_a_follower() -> None:
    """The testbed's reading: hold only a bus whose trips before and after are on the route."""
    policy = ForwardHeadwayPolicy(gain=0.4, slack_s=30, measure_at="ready", only_between_buses=True)
    model = quiet_corridor_model(policy)
    policy.reset(model)
    # trip 0 (bus 0) has no bus ahead: not held
    policy.decide(corridor_state(500, model, {0: corridor_bus(0, 3, 480), 1: corridor_bus(1, 2, 470)}))
    assert policy.holds[-1] == (0, 3, 500, 0.0)
    # bus 1 with bus 0 ahead and bus 2 behind, all on the route: held by the rule
    placed = {0: corridor_bus(0, 4, 0, mode=MOVE), 1: corridor_bus(1, 3, 740), 2: corridor_bus(2, 1, 700)}
    policy.decide(corridor_state(760, model, placed))
    assert policy.holds[-1] == (1, 3, 760, pytest.approx(30 + 0.4 * (300 - 260)))
    # bus 2 when bus 1's trip is over (parked) and bus 3 not yet out: not held
    parked = bus_state(1, DWELL, stop=0, position_m=5000.0, arrival_s=900, ordinal=1)
    policy.decide(corridor_state(1000, model, {1: parked, 2: corridor_bus(2, 3, 990)}))
    assert policy.holds[-1] == (2, 3, 1000, 0.0)
    assert policy.describe()["only_between_buses"] is True


def test_the_virtual_bus_holds_as_the_policy_on_every_command() -> None:
    """adapt_scenario (every command's way to a policy's scenario) gives the virtual bus the policy's hold."""
    corridor = corridor_scenario(stops=6, hours=1.0, noise=False)
    assert corridor.startup.virtual_hold_s == 0
    assert scenario_for(corridor, NoControlPolicy()).startup.virtual_hold_s == 0
    held = scenario_for(corridor, ForwardHeadwayPolicy(slack_s=25))
    assert (held.startup.virtual_hold_s, held.startup.virtual_hold_stops) == (25, None)
    some = scenario_for(corridor, TwoWayPolicy(slack_s=10, control_stops="2+4"))
    assert (some.startup.virtual_hold_s, some.startup.virtual_hold_stops) == (10, [2, 4])
    starts = PlantModel(some).arrivals_start_s
    plain = PlantModel(corridor).arrivals_start_s
    assert starts is not None and plain is not None
    # the riders' start moves by 10 s after each of stops 2 and 4 only
    assert [a - b for a, b in zip(starts, plain, strict=True)] == [0, 0, 0, 10, 10, 20, 20]
    assert scenario_for(corridor, ScheduleHoldingPolicy(slack_s=15)).startup.virtual_hold_s == 15
    # a scenario that sets its own virtual hold keeps it; a start from 0 s has no virtual bus to set
    own = corridor_scenario(stops=6, hours=1.0, virtual_hold_s=7.0, noise=False)
    assert scenario_for(own, ForwardHeadwayPolicy(slack_s=25)).startup.virtual_hold_s == 7
    assert scenario_for(builtin_scenario("bellaire-4bus"), ForwardHeadwayPolicy()).startup.virtual_hold_s == 0


def test_a_held_bus_boards_nobody_new_when_told() -> None:
    """board_during_hold=false: the door closes at the first ready second and riders who come wait."""
    def boarded_during_holds(board_during_hold: bool) -> tuple[int, int, RunResult]:
        policy = ForwardHeadwayPolicy(gain=0.4, slack_s=30, measure_at="ready", board_during_hold=board_during_hold)
        sc = scenario_for(corridor_scenario(stops=6, hours=1.5, noise=False), policy)
        assert sc.operations.close_doors_when_ready is (not board_during_hold)
        result = simulate(policy, BuiltinPlant(sc), seed=3, record_timing=False)
        pax = result.tables["passengers"].dropna(subset=["board_s"])
        ready = {(bus, stop): r for bus, stop, r, d in policy.holds if d > 0}  # one trip a bus on the corridor
        after = before = 0
        for row in pax.itertuples():
            r = ready.get((int(row.bus), int(row.stop)))
            if r is None:
                continue
            if row.board_s > r + 1:  # boarded in a second after the ready second r (board_s is that second + 1)
                after += 1
            else:
                before += 1
        return before, after, result

    before_open, after_open, open_run = boarded_during_holds(True)
    before_closed, after_closed, closed_run = boarded_during_holds(False)
    assert after_open > 0  # held buses board riders who come during the hold
    assert after_closed == 0 and before_closed > 0  # with the door closed nobody boards after the ready second
    assert closed_run.summary["service"]["route"]["mean_wait_s"] > open_run.summary["service"]["route"][
        "mean_wait_s"]


def test_closed_doors_change_nothing_for_a_bus_that_leaves_when_ready() -> None:
    """No control leaves at the first ready second, so closing the door then changes no table."""
    base = corridor_scenario(stops=5, hours=1.0)
    data = base.model_dump()
    data["operations"]["close_doors_when_ready"] = True
    closed = Scenario.from_dict(data, source="corridor")
    runs = [simulate(NoControlPolicy(), BuiltinPlant(sc), seed=2, record_timing=False) for sc in (base, closed)]
    for name in ("departures", "stops"):
        if name in runs[0].tables:
            pd.testing.assert_frame_equal(runs[0].tables[name], runs[1].tables[name])


def short_corridor(virtual_hold_s: float) -> Scenario:
    return corridor_scenario(stops=10, hours=3.0, virtual_hold_s=virtual_hold_s)


@pytest.mark.parametrize(("gain", "measure_at"), [(0.4, "ready"), (0.8, "arrival"), (0.8, "ready")])
def test_forward_headway_mean_hold_is_the_slack(gain: float, measure_at: str) -> None:
    """Measured between the same events of consecutive buses, E[h] = H, so the mean hold is the slack.

    (Measured from the previous departure it was slack / (1 - gain): 50 s at gain 0.4, 150 s at 0.8.)
    A 10-stop corridor for 3 h, the trips dispatched from 2700 s to 6750 s; the long corridor is
    ``benchmarks/bench_corridor.py``.
    """
    policy = ForwardHeadwayPolicy(gain=gain, slack_s=30, measure_at=measure_at)
    sc = scenario_for(short_corridor(30.0), policy)
    model = PlantModel(sc)
    result = simulate(policy, BuiltinPlant(sc), seed=1, record_timing=False)
    keep = measured_trips(model)
    holds = [d for bus, _, _, d in policy.holds if keep[model.timetable.trip_of(bus, 0)]]
    assert len(holds) > 100
    assert np.mean(holds) == pytest.approx(30.0, rel=0.10)
    # the short form of issue 23's check on corridor-35: regular at every stop, no convoy
    assert max(s["headway_cv"] for s in result.summary["service"]["stops"][1:]) < 0.2


def corridor_35_runs(name: str, params: dict[str, object], seeds: range) -> tuple[np.ndarray, list[float]]:
    """Per seed the departure-headway cv at stops 1-35 of corridor-35 as shipped, and the mean hold a visit."""
    cvs, holds = [], []
    for seed in seeds:
        policy = make_policy(name, **params)
        sc = scenario_for(builtin_scenario("corridor-35"), policy)
        model = PlantModel(sc)
        result = simulate(policy, BuiltinPlant(sc), seed=seed, record_timing=False)
        cvs.append([s["headway_cv"] for s in result.summary["service"]["stops"][1:]])
        keep = measured_trips(model)
        mine = [d for bus, _, _, d in getattr(policy, "holds", []) if keep[model.timetable.trip_of(bus, 0)]]
        holds.append(float(np.mean(mine)) if mine else 0.0)
    return np.asarray(cvs, float), holds


@pytest.mark.slow
def test_corridor_35_as_shipped_matches_the_testbed() -> None:
    """Issue 23's check, on four seeds (the twelve-seed table: benchmarks/bench_corridor.py)."""
    cv, _ = corridor_35_runs("no-control", {}, range(4))
    assert 0.12 <= cv[:, 3].mean() <= 0.2  # stop 4, the testbed's 0.12-0.2
    assert cv[:, 34].mean() > 1.5  # stop 35: bunched
    for gain in (0.4, 0.8):
        cv, holds = corridor_35_runs("forward-headway", {"gain": gain, "slack_s": 30, "measure_at": "ready"}, range(4))
        assert cv.mean(axis=0).max() < 0.2, gain  # every stop regular
        assert 20 <= np.mean(holds) <= 35, gain


@pytest.mark.slow
def test_a_shorter_corridor_runs_corridor_35s_first_stops_second_for_second() -> None:
    """What ``bench_corridor.py --stops N --hours 4`` relies on to measure stops 1-7 on hundreds of seeds.

    Nothing at a stop depends on the stops after it, and every stream is indexed so that the first
    stops draw alike: on a seed, corridor-5's stops 1-4 are corridor-35's, row for row.
    """
    tables = []
    for base in (builtin_scenario("corridor-35"), corridor_scenario(5, 4.0)):
        policy = make_policy("no-control")
        result = simulate(policy, BuiltinPlant(scenario_for(base, policy)), seed=3, record_timing=False)
        deps = result.tables["departures"]
        tables.append(deps[deps["stop"].between(1, 4)].reset_index(drop=True))
        tables.append(pd.DataFrame([result.summary["service"]["stops"][m] for m in range(1, 5)]).drop(columns="name"))
    assert len(tables[0]) > 150
    pd.testing.assert_frame_equal(tables[0], tables[2])
    pd.testing.assert_frame_equal(tables[1], tables[3])


def test_schedule_holding_keeps_a_share_of_the_arrival_lateness(model: PlantModel) -> None:
    policy = ScheduleHoldingPolicy(gain=0.25, slack_s=20)
    policy.reset(model)
    # bus 1's first trip is due at stop 1 at 296 s and ready (scheduled departure) at 316 s; stop 1
    # is the first control stop, so the virtual schedule is the timetable there
    assert policy.virtual_schedule(at_stop1(1, 0)) == (296, 316)
    # it arrives 40 s late (336 s) and is ready at 350 s (14 s of boarding, 6 s less than scheduled):
    # it leaves at 316 + 20 + 0.25 * 40 = 346 s at the earliest, so when ready, without a hold
    policy.decide(state_at(350, [garage(0), at_stop1(1, 336), garage(2), garage(3)]))
    assert policy.holds[-1] == (1, 1, 350, 0.0)
    # an early bus (arrived 286 s, ready 300 s) leaves at 316 + 20 - 2.5 = 333.5 s: D = 33.5 s
    policy.reset(model)
    policy.decide(state_at(300, [garage(0), at_stop1(1, 286), garage(2), garage(3)]))
    assert policy.holds[-1] == (1, 1, 300, pytest.approx(33.5))
    # at stop 2 the virtual bus has held the slack once already: 20 s later than the timetable
    at_stop2 = bus_state(1, DWELL, stop=2, position_m=1197.0, arrival_s=400)
    sched = model.schedule_of(at_stop2)
    assert sched is not None and policy.virtual_schedule(at_stop2) == (sched[0] + 20, sched[1] + 20)


def test_schedule_holding_at_arrival_predicts_the_dwell_from_the_bus_ahead(model: PlantModel) -> None:
    """The arrival form: D = slack + (f - 1) e_a + beta (e_a of the bus ahead - e_a), beta = rate / boarding rate."""
    policy = ScheduleHoldingPolicy(gain=0.2, slack_s=20, measure_at="arrival")
    policy.reset(model)
    first = at_stop1(0, 0)
    virtual0 = policy.virtual_schedule(first)
    assert virtual0 is not None
    # bus 0 arrives 10 s early and is ready 4 s later: the bus ahead is the virtual bus (e_a' = 0)
    a0 = int(virtual0[0]) - 10
    policy.decide(state_at(a0 + 4, [at_stop1(0, a0), garage(1), garage(2), garage(3)]))
    beta = (2.09 / 60) / 0.5  # bellaire's batch mean a minute over 0.5 riders a second
    assert policy.beta_at(1, a0 + 4) == pytest.approx(beta)
    assert policy.holds[-1][3] == pytest.approx(20 + (0.2 - 1) * -10 + beta * (0 - -10))
    # bus 1 arrives 40 s late behind it: e_a' = -10 s
    virtual1 = policy.virtual_schedule(at_stop1(1, 0))
    assert virtual1 is not None
    a1 = int(virtual1[0]) + 40
    policy.decide(state_at(a1 + 5, [leaving_stop1(0), at_stop1(1, a1), garage(2), garage(3)]))
    assert policy.holds[-1][3] == max(0.0, 20 + (0.2 - 1) * 40 + beta * (-10 - 40))
    given = ScheduleHoldingPolicy(measure_at="arrival", beta=0.5)
    given.reset(model)
    assert given.beta_at(1, 0) == 0.5 and given.describe()["beta"] == 0.5


# --- parameters and modes -------------------------------------------------------------------
@pytest.mark.parametrize(("name", "params", "match"), [
    ("forward-headway", {"gain": 1.5}, r"^`policy` forward-headway: `gain` must be from 0 to 1, got 1.5$"),
    ("forward-headway", {"slack_s": -1}, r"`slack_s` must be at least 0 s, got -1$"),
    ("forward-headway", {"target_headway_s": 0}, r"`target_headway_s` must be above 0 s, got 0$"),
    ("two-way", {"gain": "high"}, r"two-way: `gain` must be a number from 0 to 1, got 'high'$"),
    ("self-coordinating", {"gain": 1.0}, r"`gain` must be at least 0 and below 1, got 1$"),
    ("no-control", {"cruise_level": True}, r"`cruise_level` must be a number above 0, got True$"),
    ("forward-headway", {"gian": 0.5}, r"^`policy` forward-headway: unknown parameter .gian.; known: cruise_level, "
                                       r"control_stops, only_between_buses, board_during_hold, gain, slack_s, "
                                       r"target_headway_s, measure_at$"),
    ("forward-headway", {"measure_at": "departure"}, r"`measure_at` must be 'arrival' or 'ready', got 'departure'"),
    ("forward-headway", {"control_stops": 1.5},
     r"`control_stops` must be 'auto', 'all' or stop numbers joined by '\+'"),
    ("schedule-holding", {"gain": -0.1}, r"`gain` must be from 0 to 1, got -0.1"),
    ("schedule-holding", {"measure_at": "departure"}, r"`measure_at` must be 'ready' or 'arrival', got 'departure'"),
    ("forward-headway", {"board_during_hold": "no"}, r"`board_during_hold` must be"),
    ("lookahead-headway", {"target_headway_s": -3}, r"`target_headway_s` must be above 0 s, got -3$"),
    ("lookahead-headway", {"terminal_cost": "none"}, r"`terminal_cost` must be 'zero' or 'schedule', got 'none'$"),
])
def test_bad_parameters_are_one_line_config_errors(name: str, params: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        make_policy(name, **params)


@pytest.mark.parametrize(("spec", "match"), [
    (0, r"street stops 1 to 3 .*got 0"),
    ("1+x", r"'all' or stop numbers joined by '\+'"),
    ("5", r"street stops 1 to 3 .*got 5"),
    ((1, 9), r"street stops 1 to 3 .*got 9"),
])
def test_bad_control_stops_fail_on_reset(model: PlantModel, spec: object, match: str) -> None:
    policy = ForwardHeadwayPolicy(control_stops=spec)
    with pytest.raises(FieldError, match=match) as info:
        policy.reset(model)
    assert info.value.field == "policy" and info.value.path == "policy.params.control_stops"


def test_cruise_level_must_be_a_speed_level(model: PlantModel) -> None:
    with pytest.raises(ConfigError, match=r"`cruise_level` must be a speed level from 0.5 to 2 in steps of 0.5"):
        NoControlPolicy(cruise_level=0.7).reset(model)


@pytest.mark.parametrize("name", ["no-control", "forward-headway", "two-way", "self-coordinating",
                                  "schedule-holding", "lookahead-headway"])
def test_headway_strategies_refuse_a_schedule_mode_plant(name: str) -> None:
    with pytest.raises(ConfigError, match=r'needs `operations.mode = "headway"`.*schedule mode'):
        make_policy(name).reset(PlantModel(builtin_scenario("bellaire-4bus")))


def test_scenario_for_sets_the_mode_the_policy_needs() -> None:
    sc = builtin_scenario("bellaire-peak")
    assert scenario_for(sc, make_policy("baseline")) is sc
    headway = scenario_for(sc, make_policy("two-way"))
    assert headway.operations.mode == "headway"
    assert headway.model_dump(exclude={"operations"}) == sc.model_dump(exclude={"operations"})
    assert scenario_for(headway, make_policy("no-control")) is headway


def test_describe_names_every_parameter() -> None:
    policy = make_policy("forward-headway", gain=0.4, slack_s=15, control_stops="1+2")
    assert policy.describe() == {"name": "forward-headway", "operating_mode": "headway", "cruise_level": 1.0,
                                 "control_stops": "1+2", "gain": 0.4, "slack_s": 15.0, "measure_at": "arrival",
                                 "target_headway_s": None}


# --- the headway-mode look-ahead -------------------------------------------------------------
def test_lookahead_headway_follows_the_bus_ahead() -> None:
    policy = HeadwayLookaheadPolicy(horizon_s=3)
    sc = scenario_for(builtin_scenario("bellaire-4bus"), policy)
    result = simulate(policy, BuiltinPlant(sc), seed=4, duration_s=1500, record_timing=False)
    traj = result.tables["trajectory"].set_index(["bus", "t_s"])["position_m"]
    lag = round(sc.headway)
    assert policy.headway_s == lag
    # pd of bus 2 at 1400 s is where bus 1 was at 1400 - 146 s; of bus 0, bus 3's position a loop on
    assert policy.desired_position(2, 1400) == traj[(1, 1400 - lag)]
    assert policy.desired_position(0, 1400) == traj[(3, 1400 - lag)] + 2400.0
    # and that is the desired position the controller's problem tracks (the model keeps the timetable's)
    assert policy.desired_track(2, 1400, 3) == [traj[(1, 1400 - lag + k)] for k in range(4)]
    assert policy.model.desired_position(2, 1400) == PlantModel(sc).desired_position(2, 1400)
    assert policy.model.scenario is sc and policy.model.n_buses == 4
    # before the bus ahead has a history, the timetable stands in
    assert policy.desired_position(1, 10) == PlantModel(sc).desired_position(1, 10)
    # no bus leaves a street stop before its desired position has left it, unless the plant forces it
    deps = result.tables["departures"].dropna(subset=["departure_s"])
    checked = 0
    for row in deps[deps["stop"] != 0].itertuples():
        forced = row.departure_s - row.arrival_s >= (row.scheduled_departure_s - row.scheduled_arrival_s) + 300
        zone_end = (row.trip // 4) * 2400.0 + 600.0 * row.stop + 5.0
        if not forced:
            assert policy.desired_position(row.bus, row.departure_s + 1) >= zone_end
            checked += 1
    assert checked > 10


# --- bunching on bellaire-peak ----------------------------------------------------------------
def headway_cv(result: RunResult) -> list[float]:
    return [s["headway_cv"] for s in result.summary["service"]["stops"]]


@pytest.fixture(scope="module")
def peak_runs() -> dict[str, list[list[float]]]:
    sc = builtin_scenario("bellaire-peak")
    out: dict[str, list[list[float]]] = {}
    for name in ("no-control", "forward-headway"):
        out[name] = []
        for seed in range(3):
            policy = make_policy(name)
            out[name].append(headway_cv(simulate(policy, BuiltinPlant(scenario_for(sc, policy)),
                                                 seed=seed, record_timing=False)))
    return out


def test_without_control_bellaire_peak_bunches_along_the_route(peak_runs: dict[str, list[list[float]]]) -> None:
    for cv in peak_runs["no-control"]:
        assert cv[3] > cv[1]  # every seed: less regular at the last stop than at the first
    mean = np.mean(peak_runs["no-control"], axis=0)
    assert mean[1] < mean[2] < mean[3]  # and on average it grows stop after stop
    assert mean[3] > 0.6


def test_forward_headway_holding_reduces_bunching(peak_runs: dict[str, list[list[float]]]) -> None:
    for free, held in zip(peak_runs["no-control"], peak_runs["forward-headway"], strict=True):
        assert held[3] < free[3]  # every seed: more regular at the last stop
    free_mean = np.mean(peak_runs["no-control"], axis=0)
    held_mean = np.mean(peak_runs["forward-headway"], axis=0)
    assert np.all(held_mean[1:] < free_mean[1:])
    # (the default slack 20 s is now the mean hold; measured from the previous departure it was 40 s)
    assert held_mean[3] < 0.8 * free_mean[3]
    # holding slows the growth along the route (with the default 20 s mean hold it no longer stops it)
    assert held_mean[3] - held_mean[1] < 0.5 * (free_mean[3] - free_mean[1])


# --- the plant's invariants hold for every strategy --------------------------------------------
def check_invariants(result: RunResult, sc: Scenario) -> None:
    tables = result.tables
    traj, pax, deps, stops = tables["trajectory"], tables["passengers"], tables["departures"], tables["stops"]
    lam, top, capacity = sc.speed.level_step, sc.speed.max_level, sc.boarding.capacity
    # passengers conserved: every queue value is the ledger's count of arrived and not yet boarded
    arrival = pax["arrival_s"].to_numpy()
    board = pax["board_s"].fillna(np.iinfo(np.int64).max).astype("int64").to_numpy()
    for m in range(sc.n_stops):
        s = stops[stops["stop"] == m]
        at = pax["stop"].to_numpy() == m
        t = s["t_s"].to_numpy()[:, None]
        expected = ((arrival[at][None, :] <= t) & (board[at][None, :] > t)).sum(axis=1)
        assert np.array_equal(s["waiting"].to_numpy(), expected)
    boarded = pax[pax["board_s"].notna()]
    assert (boarded["board_s"] >= boarded["arrival_s"]).all()
    rode = boarded[boarded["alight_s"].notna()]
    assert (rode["alight_s"] >= rode["board_s"]).all()
    # riders on board are the ledger's boarded minus alighted, every second, and never above capacity
    assert traj["onboard"].max() <= capacity
    for bus, tr in traj.groupby("bus"):
        mine = boarded[boarded["bus"] == bus]
        on = mine["board_s"].astype("int64").to_numpy()
        off = mine["alight_s"].astype("float").fillna(np.inf).to_numpy()
        t = tr["t_s"].to_numpy()[:, None]
        ledger = (on[None, :] <= t).sum(axis=1) - (off[None, :] <= t).sum(axis=1)
        assert np.array_equal(tr["onboard"].to_numpy(), ledger)
    # speed limits: levels on the grid, one step a second, never 0 between stops
    for _, tr in traj.groupby("bus"):
        u = tr["speed_ratio"].to_numpy()
        assert np.all((u >= -1e-9) & (u <= top + 1e-9))
        assert np.allclose(np.round(u / lam) * lam, u)
        assert np.all(np.abs(np.diff(u)) <= lam + 1e-9)
    # departures: the depot never early; in schedule mode no stop early; in headway mode the hold cap
    done = deps.dropna(subset=["departure_s", "scheduled_departure_s"])
    early = done["departure_s"] < done["scheduled_departure_s"]
    assert not early[done["stop"] == 0].any()
    if sc.operations.mode == "schedule":
        assert not early.any()
        assert all(b["departures_before_schedule"] == 0 for b in result.summary["buses"])
    else:
        dwell = done["departure_s"] - done["arrival_s"]
        cap = done["scheduled_departure_s"] - done["scheduled_arrival_s"] + sc.operations.max_hold_s
        assert (dwell[done["stop"] != 0] <= cap[done["stop"] != 0]).all()


ALL_POLICIES = sorted(POLICIES)


@pytest.mark.parametrize("name", ALL_POLICIES)
def test_every_strategy_keeps_the_plant_invariants(name: str) -> None:
    base = builtin_scenario("bellaire-peak")
    for seed in (0, 1):
        policy = make_policy(name, horizon_s=3) if has_param(name, "horizon_s") else make_policy(name)
        sc = scenario_for(base, policy)
        check_invariants(simulate(policy, BuiltinPlant(sc), seed=seed, duration_s=800, record_timing=False), sc)


def crowded(capacity: int, scale: float, cv: float, startup: dict[str, object] | None = None) -> Scenario:
    data = builtin_scenario("bellaire-peak").model_dump()
    data["boarding"]["capacity"] = capacity
    data["demand"]["scale"] = scale
    data["traffic"]["cv"] = cv
    if startup is not None:
        data["startup"] = startup
    return Scenario.from_dict(data)


startups = st.one_of(st.none(), st.fixed_dictionaries({
    "arrivals": st.sampled_from(["from_start", "after_virtual_bus"]),
    "virtual_hold_s": st.sampled_from([0.0, 20.0]), "warmup_s": st.sampled_from([0, 150, 400])}))


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(name=st.sampled_from([n for n in ALL_POLICIES if not has_param(n, "horizon_s")]),
       seed=st.integers(0, 2**31 - 1), capacity=st.integers(3, 40), scale=st.floats(0.3, 3.0),
       cv=st.floats(0.0, 0.5), measure_at=st.sampled_from(["arrival", "ready"]), startup=startups)
def test_invariants_hold_for_any_strategy_seed_and_crowding(name: str, seed: int, capacity: int, scale: float,
                                                             cv: float, measure_at: str,
                                                             startup: dict[str, object] | None) -> None:
    policy = make_policy(name, measure_at=measure_at) if has_param(name, "measure_at") else make_policy(name)
    sc = scenario_for(crowded(capacity, scale, cv, startup), policy)
    result = simulate(policy, BuiltinPlant(sc), seed=seed, duration_s=600, record_timing=False)
    check_invariants(result, sc)
    assert isinstance(result.tables["departures"], pd.DataFrame)


def test_every_policy_declares_its_horizon_and_operating_mode() -> None:
    from safestop.model.rules import MAX_HORIZON_S

    for name in POLICIES:
        policy = make_policy(name)
        assert policy.horizon_s is None or 1 <= policy.horizon_s <= MAX_HORIZON_S, name
        assert policy.operating_mode in (None, "schedule", "headway"), name
    assert make_policy("baseline").horizon_s is None and make_policy("baseline").operating_mode is None
    assert make_policy("lookahead", horizon_s=7).horizon_s == 7
    assert make_policy("lookahead", horizon_s="trip").horizon_s == MAX_HORIZON_S
    lookahead = make_policy("lookahead")  # the scenario's horizon, known once reset
    lookahead.reset(PlantModel(builtin_scenario("bellaire")))
    assert lookahead.horizon_s == builtin_scenario("bellaire").controller.horizon_s
    for name in ("no-control", "forward-headway", "two-way", "self-coordinating", "lookahead-headway"):
        policy = make_policy(name)
        assert policy.operating_mode == "headway"
        assert policy.adapt_scenario(builtin_scenario("bellaire")).operations.mode == "headway"
