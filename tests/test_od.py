"""Origin-destination alighting (``alighting.od``): the rule, its validation, the draws and the controller.

docs/model.md, "Origin-destination alighting", states the rule these tests check clause by clause.
"""

from __future__ import annotations

import math
from collections import Counter
from typing import Any

import numpy as np
import pandas as pd
import pytest

from oracle import assert_equals_oracle, walk_states
from safestop.control import LookaheadProblem, solve
from safestop.control.trip import solve_long
from safestop.errors import ScenarioError
from safestop.model import rules
from safestop.model.builtin import _bellaire
from safestop.model.events import Alighted, Boarded, Departed
from safestop.model.plant import DWELL, MOVE, BusState, PlantModel, PlantState, advance, initial_state
from safestop.model.randomness import ExogenousProcess
from safestop.model.scenario import Scenario
from safestop.policies import make_policy
from safestop.serve.adapter import bus_state, expected_destinations, plant_state
from safestop.sim.simulator import BuiltinPlant, simulate
from test_controller import _small_scenario

OD4 = [[1.0, 2.0, 3.0, 4.0], [2.0, 0.0, 1.0, 1.0], [1.0, 0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0]]


def _od_scenario(od: list[list[float]] = OD4, **changes: Any) -> Scenario:
    data = _bellaire()
    data["alighting"] = {"od": od}
    data.update(changes)
    return Scenario.from_dict(data, source="test")


def _od_table(rng: np.random.Generator, n: int) -> list[list[float]]:
    """A random valid table: each row's entries downstream on the trip (or the depot), a positive sum."""
    table = []
    for i in range(n):
        row = [0.0] * n
        allowed = [0, *range(i + 1, n)]
        for j in allowed:
            row[j] = float(rng.integers(0, 4))
        if not sum(row):
            row[allowed[-1]] = 1.0
        table.append(row)
    return table


# --- the rule, function by function -----------------------------------------------------------------


def test_destination_distribution_is_the_row_normalised() -> None:
    dist = rules.destination_distribution([1.0, 0.0, 3.0, 4.0])
    assert dist.values.tolist() == [0, 2, 3]
    assert dist.probs.tolist() == pytest.approx([0.125, 0.375, 0.5])


def test_arrival_lets_off_exactly_the_riders_bound_for_the_stop() -> None:
    assert rules.od_arrival(2, 9, (1, 0, 5, 3)) == (9, 5, (1, 0, 0, 3))
    assert rules.od_arrival(1, 4, (1, 0, 0, 3)) == (4, 0, (1, 0, 0, 3))  # nobody bound for it
    assert rules.od_arrival(0, 7, (4, 0, 0, 3)) == (0, 0, (0, 0, 0, 0))  # the depot empties the bus


def test_boarding_and_forced_departure_move_riders_between_destinations() -> None:
    assert rules.od_board((0, 1, 0, 0), [3, 0, 3]) == (1, 1, 0, 2)
    assert rules.od_board((0, 1, 0, 0), []) == (0, 1, 0, 0)
    assert rules.od_depart((1, 0, 0, 2), 3, 3) == (1, 0, 0, 5)  # three riders not let off: off at the next stop
    assert rules.od_depart((1, 0, 0, 2), 2, 0) == (3, 0, 0, 2)  # from the last stop: the depot
    assert rules.od_depart((1, 0, 0, 2), 0, 2) == (1, 0, 0, 2)


# --- validation -------------------------------------------------------------------------------------


@pytest.mark.parametrize(("od", "share", "message"), [
    ([[0, 1, 1], [1, 0, 1]], None, "`alighting.od[0]` must have 2 entries, one a stop as the table has rows, got 3"),
    ([[0, 1, 1], [1, 0, 1], [1, 0, 0]], None, "`alighting.od` must have 4 rows (one per stop), got 3"),
    ([[0, 1, 1, 1], [1, 0, 1, 1], [1, 0, 0, 1], [1, 0, 0, -2]], None,
     "`alighting.od[3][3]` must be a count or share >= 0, got -2"),
    ([[0, 1, 1, 1], [1, 0, 1, 1], [1, 0.5, 0, 1], [1, 0, 0, 0]], None,
     "`alighting.od[2][1]` must be 0: a rider boarding at stop 2 alights downstream on its trip "
     "(stops 3 to 3 or the depot 0), got 0.5"),
    ([[0, 1, 1, 1], [1, 1, 1, 1], [1, 0, 0, 1], [1, 0, 0, 0]], None,
     "`alighting.od[1][1]` must be 0: a rider boarding at stop 1 alights downstream on its trip "
     "(stops 2 to 3 or the depot 0), got 1"),
    ([[0, 1, 1, 1], [1, 0, 1, 1], [1, 0, 0, 1], [0, 0, 0, 1]], None,
     "`alighting.od[3][3]` must be 0: a rider boarding at stop 3 alights downstream on its trip "
     "(the depot 0), got 1"),
    ([[0, 1, 1, 1], [0, 0, 0, 0], [1, 0, 0, 1], [1, 0, 0, 0]], None,
     "`alighting.od[1]` must have a positive sum: give the riders boarding at stop 1 a destination "
     "(if nobody boards there, put 1 in column 0, the depot)"),
    (OD4, [0.0, 0.5, 0.5, 1.0],
     "`alighting.od` and `alighting.share` must not both be set: the table gives each rider's destination, "
     "the shares a draw per stop"),
    ([[1.0]], None, "`alighting.od` must have one row per stop (at least 2), got 1"),
])
def test_a_bad_table_is_refused_naming_the_entry(od: list[list[float]], share: list[float] | None,
                                                 message: str) -> None:
    data = _bellaire()
    data["alighting"] = {"od": od} if share is None else {"od": od, "share": share}
    with pytest.raises(ScenarioError) as err:
        Scenario.from_dict(data, source="test")
    assert str(err.value) == f"test: {message}"


def test_a_non_finite_entry_is_refused() -> None:
    text = _od_scenario().to_toml().replace("[1.0, 2.0, 3.0, 4.0]", "[1.0, inf, 3.0, 4.0]")
    with pytest.raises(ScenarioError, match=r"`alighting.od\[0\]\[1\]` must be a finite number, got inf"):
        Scenario.from_toml(text, source="test")


def test_toml_and_a_plain_mapping_carry_the_table() -> None:
    sc = _od_scenario()
    text = sc.to_toml()
    assert "od = [\n    [1.0, 2.0, 3.0, 4.0],\n    [2.0, 0.0, 1.0, 1.0]," in text
    assert Scenario.from_toml(text) == sc
    assert Scenario.from_dict(sc.model_dump(mode="json"), strict=True) == sc
    # counts or shares: a row is normalised, so scaling it changes nothing
    scaled = _od_scenario([[x / 10 for x in row] for row in OD4])
    for m in range(4):
        a, b = sc.alighting.destination_distribution(m), scaled.alighting.destination_distribution(m)
        assert a.values.tolist() == b.values.tolist() and a.probs == pytest.approx(b.probs)


# --- the plant --------------------------------------------------------------------------------------


def _dwelling_state(model: PlantModel, t_s: int, stop: int, onboard_to: tuple[int, ...], to_alight: int = 0,
                    queue: int = 0) -> PlantState:
    state = PlantState(t_s, [BusState(0)], [0] * model.n_stops, [0] * model.n_stops)
    bus = state.buses[0]
    bus.mode, bus.stop, bus.arrival_s, bus.position_m, bus.traffic_mps = DWELL, stop, t_s, model.theta[stop], 5.0
    bus.traffic_draw_mps = 5.0
    bus.onboard_to, bus.to_alight, bus.onboard = onboard_to, to_alight, sum(onboard_to) + to_alight
    state.queues[stop] = queue
    return state


def test_each_boarder_takes_its_stops_next_destination_draw(scripted: Any, driver: Any) -> None:
    """The k-th boarder at a stop (every bus counted) asks for draw k of that stop; the bus keeps it."""
    model = PlantModel(_od_scenario())
    state = _dwelling_state(model, 120, 1, (0, 0, 0, 0), queue=3)
    state.boarders[1] = 7  # seven riders boarded at stop 1 before (on any bus)
    exo = scripted(destinations={(1, 7): 3, (1, 8): 0, (1, 9): 2})
    run = driver(model, state, exo)
    run.run(8)
    assert exo.destination_calls == [(1, 7), (1, 8), (1, 9)]
    assert [ev.destinations for ev in run.of_kind(Boarded)] == [(3,), (0,), (2,)]
    assert state.boarders == [0, 10, 0, 0]
    bus = state.buses[0]
    assert bus.onboard == 3 and bus.onboard_to == (1, 0, 1, 1) and bus.to_alight == 0


def test_arrival_alights_the_riders_bound_for_the_stop_without_a_draw(scripted: Any, driver: Any) -> None:
    """On arrival the bus lets off exactly its riders bound for the stop; the alighting stream is not read."""
    model = PlantModel(_od_scenario())
    state = _dwelling_state(model, 150, 1, (2, 0, 3, 1))
    exo = scripted(alight_default=5)
    run = driver(model, state, exo)
    run.run_until(lambda s: s.buses[0].mode == DWELL and s.buses[0].stop == 2)
    bus = state.buses[0]
    assert bus.to_alight == 3 and bus.onboard == 6 and bus.onboard_to == (2, 0, 0, 1)
    assert exo.alighting_calls == []
    run.run_until(lambda s: s.buses[0].to_alight == 0)
    assert sum(ev.n for ev in run.of_kind(Alighted) if ev.stop == 2) == 3
    assert state.buses[0].onboard == 3


def test_the_depot_empties_the_bus(scripted: Any, driver: Any) -> None:
    model = PlantModel(_od_scenario())
    state = _dwelling_state(model, 500, 3, (4, 0, 0, 0))
    run = driver(model, state, scripted())
    run.run_until(lambda s: s.buses[0].mode == DWELL and s.buses[0].stop == 0)
    bus = state.buses[0]
    assert bus.onboard == 0 and bus.to_alight == 0 and bus.onboard_to == (0, 0, 0, 0)
    assert [ev.n for ev in run.of_kind(Alighted)] == [4]


def test_riders_a_forced_departure_did_not_let_off_alight_at_the_next_stop(scripted: Any, driver: Any) -> None:
    """Stop 2 is due 290-320 s; arriving at 300 s with 20 riders for it, 2 s a rider, 15 are off at 330 s.

    The bus is forced out at ``t_arr + (d - a) = 330`` s; the 5 still on alight at stop 3.
    """
    model = PlantModel(_od_scenario())
    state = _dwelling_state(model, 300, 2, (0, 0, 0, 1), to_alight=20)
    run = driver(model, state, scripted())
    run.run_until(lambda s: s.buses[0].mode == MOVE)
    bus = state.buses[0]
    assert [ev.t_s for ev in run.of_kind(Departed)] == [330]
    assert bus.to_alight == 0 and bus.onboard == 6 and bus.onboard_to == (0, 0, 0, 6)  # retargeted to stop 3
    run.run_until(lambda s: s.buses[0].mode == DWELL)
    assert state.buses[0].stop == 3 and state.buses[0].to_alight == 6


def test_a_state_without_destinations_is_refused_unless_the_bus_is_empty(scripted: Any) -> None:
    model = PlantModel(_od_scenario())
    state = PlantState(150, [BusState(0)], [0, 0, 0, 0])  # a bus in the garage, no OD fields
    advance(model, state, [0], scripted())
    assert state.boarders == [0, 0, 0, 0] and state.buses[0].onboard_to == (0, 0, 0, 0)
    bad = _dwelling_state(model, 150, 1, (0, 0, 2, 0))
    bad.buses[0].onboard_to = ()
    with pytest.raises(ValueError, match="bus 0 has 2 riders on board and no destinations"):
        advance(model, bad, [0], scripted())
    bad.buses[0].onboard_to = (0, 0, 1, 0)
    with pytest.raises(ValueError, match=r"must add up to the 2 riders on board"):
        advance(model, bad, [0], scripted())


def test_copy_and_key_cover_the_od_fields() -> None:
    model = PlantModel(_od_scenario())
    state = _dwelling_state(model, 150, 1, (1, 0, 2, 0))
    state.boarders[1] = 4
    other = state.copy()
    assert other.key() == state.key()
    other.boarders[1] = 5
    other.buses[0].onboard_to = (1, 0, 1, 1)
    assert state.boarders[1] == 4 and state.buses[0].onboard_to == (1, 0, 2, 0)
    assert other.key() != state.key()


def _destinations_by_stop(scenario: Scenario, policy: str, seed: int, seconds: int) -> dict[int, list[int]]:
    model = PlantModel(scenario)
    exo = ExogenousProcess(scenario, seed)
    state = initial_state(model, exo)
    pol = make_policy(policy)
    pol.reset(model)
    out: dict[int, list[int]] = {m: [] for m in range(model.n_stops)}
    for _ in range(seconds):
        events: list[Any] = []
        advance(model, state, pol.decide(state), exo, events)
        for ev in events:
            if isinstance(ev, Boarded):
                out[ev.stop].extend(ev.destinations)
        bus = state.buses[0]
        assert sum(bus.onboard_to) + bus.to_alight == bus.onboard
    return out


def test_a_passengers_destination_is_the_same_under_two_policies() -> None:
    """Common random numbers: the k-th boarder at a stop is its k-th passenger, whatever the policy."""
    sc = _od_scenario()
    base = _destinations_by_stop(sc, "baseline", 11, 1800)
    ctrl = _destinations_by_stop(sc, "lookahead", 11, 1800)
    compared = 0
    for m in range(sc.n_stops):
        n = min(len(base[m]), len(ctrl[m]))
        assert base[m][:n] == ctrl[m][:n]
        compared += n
    assert compared > 100


def test_realised_shares_match_the_table() -> None:
    """A long run: each origin's destinations drawn and alighted in the table's shares, within noise.

    Doors fast enough that no forced departure carries a rider on (so the realised alighting stop is
    the drawn one); the riders still on board when the run ends (one trip's) are not counted.
    """
    data = _bellaire()
    data["alighting"] = {"od": OD4}
    data["boarding"] = {"board_rate_pps": 2.0, "alight_rate_pps": 5.0, "capacity": 100}
    data["timetable"]["service_span_s"] = 4 * 3600
    sc = Scenario.from_dict(data)
    result = simulate(make_policy("baseline"), BuiltinPlant(sc), seed=5, duration_s=4 * 3600)
    od = result.od_counts()
    for i, row in enumerate(OD4):
        got = od[od["origin"] == i].set_index("destination")["riders"]
        n = int(got.sum())
        assert n > 300
        for j, weight in enumerate(row):
            p = weight / sum(row)
            count = int(got.get(j, 0))
            assert abs(count - n * p) <= 4.5 * math.sqrt(n * p * (1 - p)) + 1, (i, j, count, n * p)
    pax = result.tables["passengers"]
    assert len(pax[pax["board_s"].notna() & pax["alight_s"].isna()]) < 0.05 * len(pax)


def test_same_seed_same_bytes(tmp_path: Any) -> None:
    sc = _od_scenario()
    runs = [simulate(make_policy("lookahead"), BuiltinPlant(sc), seed=3, duration_s=900, record_timing=False)
            for _ in range(2)]
    for name, table in runs[0].tables.items():
        pd.testing.assert_frame_equal(table, runs[1].tables[name])
    runs[0].write(tmp_path / "a", figures=False)
    runs[1].write(tmp_path / "b", figures=False)
    for name in ("passengers", "od", "trajectory", "departures"):
        assert (tmp_path / "a" / f"{name}.parquet").read_bytes() == (tmp_path / "b" / f"{name}.parquet").read_bytes()
    od = pd.read_parquet(tmp_path / "a" / "od.parquet")
    assert list(od.columns) == ["origin", "destination", "riders"] and od["riders"].sum() > 0
    other = simulate(make_policy("lookahead"), BuiltinPlant(sc), seed=4, duration_s=900, record_timing=False)
    assert not other.tables["passengers"].equals(runs[0].tables["passengers"])


def test_a_run_without_the_table_writes_no_od_file(tmp_path: Any) -> None:
    sc = Scenario.from_dict(_bellaire())
    simulate(make_policy("baseline"), BuiltinPlant(sc), seed=0, duration_s=200).write(tmp_path / "r", figures=False)
    assert not (tmp_path / "r" / "od.parquet").exists()


def test_passengers_are_conserved_and_follow_their_destinations() -> None:
    """Four buses, small doors: every second the riders on board are those boarded less those alighted.

    And every rider alights downstream of its stop on the trip (or at the depot), at its drawn
    destination unless a forced departure carried it on to a later stop.
    """
    sc = _od_scenario(boarding={"board_rate_pps": 1.0, "alight_rate_pps": 0.1, "capacity": 12},
                      timetable={"nominal_speed_mps": 5.0, "buses": 4, "service_span_s": 3600})
    result = simulate(make_policy("lookahead"), BuiltinPlant(sc), seed=9, duration_s=3600, record_timing=False)
    plant = BuiltinPlant(sc)
    policy = make_policy("lookahead")
    policy.reset(plant.model)
    state, _ = plant.reset(seed=9)
    on = off = carried = 0
    for _ in range(3600):
        before = {b.index: b.onboard_to for b in state.buses}
        state, _, info = plant.step(policy.decide(state))
        for ev in info.events:
            if isinstance(ev, Boarded):
                on += ev.n
                assert all(j == 0 or j > ev.stop for j in ev.destinations)
            elif isinstance(ev, Alighted):
                off += ev.n
            elif isinstance(ev, Departed) and ev.stop:
                carried += sum(state.buses[ev.bus].onboard_to) - sum(before[ev.bus])
        assert sum(b.onboard for b in state.buses) == on - off
        for b in state.buses:
            assert sum(b.onboard_to) + b.to_alight == b.onboard
    assert carried > 0  # some forced departures carried riders on
    pax = result.tables["passengers"]
    done = pax[pax["alight_stop"].notna()]
    assert ((done["alight_stop"] == 0) | (done["alight_stop"] > done["stop"])).all()
    assert int(result.tables["departures"]["alighted"].sum()) == len(done)


# --- the controllers --------------------------------------------------------------------------------


def _od_states(rng: np.random.Generator, count: int, mode: str | None = None, short: bool = False,
               tiny: bool = False, board_time: bool = False) -> list[tuple[PlantModel, PlantState]]:
    """States reached by random feasible play on small one-bus scenarios with random OD tables.

    ``short``: three stops 6 m apart on an 18 m loop, doors of one rider a second and dwells of a
    few seconds, so a rider who boards at a stop is at the next within a few seconds.
    ``board_time``: boarding times per rider of 1 or 2 s as well.
    """
    out: list[tuple[PlantModel, PlantState]] = []
    while len(out) < count:
        data = _small_scenario(rng, tiny=tiny).model_dump()
        if short:
            data["route"] = {"loop_length_m": 18.0, "zone_half_width_m": 1.5, "stops": [
                {"name": f"s{m}", "position_m": 6.0 * m, "dwell_s": int(rng.integers(1, 4))} for m in range(3)]}
            data["speed"] = {"level_step": 1.0, "max_level": 2.0}
            data["traffic"] = {"factor_mps": 2.0}
            data["timetable"] = {"nominal_speed_mps": 2.0, "buses": 1, "service_span_s": 600}
            data["boarding"] = {"board_rate_pps": 1.0, "alight_rate_pps": float(rng.choice([0.5, 1.0])),
                                "capacity": int(rng.integers(3, 10))}
            data["demand"] = {"period_s": int(rng.integers(3, 8)), "values": [0, 1], "cdf": [0.5, 1.0]}
        if mode is not None:
            data["operations"]["mode"] = mode
        data["alighting"]["od"] = _od_table(rng, len(data["route"]["stops"]))
        if board_time:  # boarding times per rider (1 or 2 s) instead of the door rate
            data["boarding"]["board_rate_pps"] = 0.5
            data["boarding"]["board_time_s"] = {"values": [1, 2], "cdf": [float(rng.choice([0.3, 0.7])), 1.0]}
        sc = Scenario.from_dict(data)
        model = PlantModel(sc)
        exo = ExogenousProcess(sc, int(rng.integers(0, 10**6)))
        state = initial_state(model, exo)
        out += [(model, st) for st in walk_states(model, state, exo, rng, int(rng.integers(5, 150)))]
    return out[:count]


@pytest.mark.parametrize("mode", ["schedule", "headway"])
@pytest.mark.parametrize("horizon_s", [1, 3, 5])
def test_dp_equals_the_oracle_with_an_od_table(mode: str, horizon_s: int) -> None:
    rng = np.random.default_rng(4000 + horizon_s + (mode == "headway"))
    for model, state in _od_states(rng, 40, mode, tiny=horizon_s >= 5):
        assert_equals_oracle(model, state, horizon_s)


@pytest.mark.parametrize("mode", ["schedule", "headway"])
def test_dp_equals_the_oracle_when_a_rider_boards_and_alights_within_the_horizon(mode: str) -> None:
    """A short segment: riders who board at a stop reach the next, and their destinations decide its dwell."""
    rng = np.random.default_rng(4100 + (mode == "headway"))
    horizon_s = 7
    within = 0
    for model, state in _od_states(rng, 400, mode, short=True):
        bus = state.buses[0]
        sched = model.schedule_of(bus)
        if not (bus.mode == DWELL and bus.stop != 0 and state.queues[bus.stop] and sched is not None
                and sched[1] <= state.t_s + 2):
            continue
        assert_equals_oracle(model, state, horizon_s)
        within += 1
        if within >= 12:
            break
    assert within >= 12


def test_exact_and_aggregated_agree_with_a_deterministic_od_table() -> None:
    """Rows of one destination each and point-mass demand: nothing is random, and both programs agree."""
    data = _bellaire()
    data["demand"] = {"values": [2], "cdf": [1.0]}
    data["alighting"] = {"od": [[0, 0, 1, 0], [0, 0, 0, 1], [1, 0, 0, 0], [1, 0, 0, 0]]}
    sc = Scenario.from_dict(data)
    model = PlantModel(sc)
    exo = ExogenousProcess(sc, 0)
    state = initial_state(model, exo)
    policy = make_policy("lookahead", horizon_s=5)
    policy.reset(model)
    compared = 0
    for t in range(700):
        if len(model.feasible_levels(state, state.buses[0])) > 1 and t % 3 == 0:
            exact = solve(LookaheadProblem(model, state, 0, 15))
            fluid = solve_long(model, state, 0, 15)
            assert fluid.expected_cost == pytest.approx(exact.expected_cost, rel=1e-9)
            assert fluid.first_level == exact.first_level
            compared += 1
        advance(model, state, policy.decide(state), exo)
    assert compared > 50


def test_the_service_splits_a_live_bus_by_the_expected_composition() -> None:
    """A bus heading to stop 2 with 10 riders: from the depot and stop 1, bound for 2, 3 or the depot."""
    model = PlantModel(_od_scenario())
    bus = bus_state(0, MOVE, 0, 2, 900.0, 2, 0, 10, 5.0)
    # rates equal at every stop (bellaire): weights row0 = (.1, .2, .3, .4), row1 = (.5, 0, .25, .25)
    # over the stops ahead {2, 3, 0}: 2 -> .55, 3 -> .65, 0 -> .6, of 1.8
    assert expected_destinations(model, bus, 120) == (3, 0, 3, 4)
    state = plant_state(120, [bus], [0, 0, 0, 0], model)
    assert state.buses[0].onboard_to == (3, 0, 3, 4) and sum(state.buses[0].onboard_to) == 10
    dwelling = bus_state(0, DWELL, 0, 3, 1800.0, 0, 100, 7, 5.0)
    assert expected_destinations(model, dwelling, 120) == (7, 0, 0, 0)  # after the last stop: the depot
    at_depot = bus_state(0, DWELL, 0, 0, 0.0, 0, 0, 10, 5.0)
    assert expected_destinations(model, at_depot, 0) == (1, 2, 3, 4)
    plan = solve(LookaheadProblem(model, state, 0, 5))
    assert plan.success
    assert plant_state(120, [bus_state(0, MOVE, 0, 2, 900.0, 2, 0, 10, 5.0)], [0, 0, 0, 0]).buses[0].onboard_to == ()


def test_destination_streams_leave_the_other_streams_unchanged() -> None:
    """Spawning the destination stream changes no arrival, alighting or traffic draw of a seed."""
    plain, od = Scenario.from_dict(_bellaire()), _od_scenario()
    a, b = ExogenousProcess(plain, 21), ExogenousProcess(od, 21)
    assert [a.arrivals(m, t) for m in range(4) for t in range(0, 6000, 60)] == [
        b.arrivals(m, t) for m in range(4) for t in range(0, 6000, 60)]
    assert [a.alighting(0, v) for v in range(50)] == [b.alighting(0, v) for v in range(50)]
    dist = od.alighting.destination_distribution(0)
    drawn = Counter(b.destination(0, k, dist) for k in range(4000))
    assert [drawn[j] / 4000 for j in range(4)] == pytest.approx([0.1, 0.2, 0.3, 0.4], abs=0.03)


def test_where_the_riders_are_bound_can_change_the_best_level() -> None:
    """Why the program branches on a destination when the rider boards, not when the bus reaches the stop.

    Two states alike but for where the riders on board are bound (all for the next stop, or all for
    the depot): the best first level differs in some states. So the information a boarding reveals is
    worth something, and an expectation that drew the destinations only on arrival (the policy
    blind to them until then) would be above the oracle's there.
    """
    rng = np.random.default_rng(2)
    for model, state in _od_states(rng, 1500, "schedule"):
        bus = state.buses[0]
        nxt = bus.stop if bus.mode == MOVE else (bus.stop + 1) % model.n_stops
        riders = bus.onboard - bus.to_alight
        if bus.mode == 0 or nxt == 0 or not riders:
            continue
        plans = []
        for bound in (nxt, 0):
            other = state.copy()
            other.buses[0].onboard_to = tuple(riders if j == bound else 0 for j in range(model.n_stops))
            plans.append(solve(LookaheadProblem(model, other, 0, 6)))
        if plans[0].first_level != plans[1].first_level:
            return
    raise AssertionError("no state where the destinations change the best level")


def test_the_command_line_shows_the_table_and_refuses_a_bad_one(capsys: Any, tmp_path: Any) -> None:
    from cli_support import run_cli
    from test_cli import assert_one_line_error

    code, out, _ = run_cli(capsys, "scenario", "show", "bellaire-od")
    assert code == 0 and "alighting: origin-destination table" in out
    assert "30%  40%  20%  10%" in out  # the depot's riders: to stops 1, 2, 3, and the whole loop
    bad = _od_scenario().to_toml().replace("[2.0, 0.0, 1.0, 1.0]", "[2.0, 3.0, 1.0, 1.0]")
    (tmp_path / "bad.toml").write_text(bad, encoding="utf-8")
    code, _, err = run_cli(capsys, "scenario", "validate", str(tmp_path / "bad.toml"))
    assert_one_line_error(code, err, "alighting.od[1][1]")
    assert "a rider boarding at stop 1 alights downstream on its trip" in err


def test_the_oracle_branches_on_every_boarders_destination(scripted: Any) -> None:
    """The replay finds a destination draw for each rider boarding in the second, with the row's outcomes."""
    from safestop.control.bruteforce import _outcomes

    rng = np.random.default_rng(78)
    boarding = 0
    for model, state in _od_states(rng, 300):
        bus = state.buses[0]
        for level in model.feasible_levels(state, bus):
            events: list[Any] = []
            advance(model, state.copy(), [level], scripted(), events)
            riders = [(ev.stop, ev.n) for ev in events if isinstance(ev, Boarded)]
            expected = 1
            if (state.t_s + 1) % model.period == 0:
                for m in range(model.n_stops):
                    expected *= len(model.batch_distribution(m, state.t_s + 1).values)
            assert model.destinations is not None
            for stop, n in riders:
                expected *= len(model.destinations[stop].values) ** n
                boarding += n
            outcomes = _outcomes(model, state, level)
            assert len(outcomes) == expected
            assert sum(p for p, _, _ in outcomes) == pytest.approx(1.0, abs=1e-12)
    assert boarding > 20


def test_the_sumo_plant_draws_the_same_destinations() -> None:
    """SUMO moves the buses; the passengers, their destinations included, are the run's own draws."""
    pytest.importorskip("libsumo", reason="the sumo extra is not installed")
    from safestop.plants.sumo.plant import SumoPlant

    sc = _od_scenario()
    drawn: list[dict[int, list[int]]] = []
    for plant in (SumoPlant(sc), BuiltinPlant(sc)):
        policy = make_policy("baseline")
        policy.reset(plant.model)
        state, _ = plant.reset(seed=2)
        by_stop: dict[int, list[int]] = {m: [] for m in range(sc.n_stops)}
        for _ in range(900):
            state, _, info = plant.step(policy.decide(state))
            for ev in info.events:
                if isinstance(ev, Boarded):
                    by_stop[ev.stop].extend(ev.destinations)
            bus = state.buses[0]
            assert sum(bus.onboard_to) + bus.to_alight == bus.onboard
        plant.close()
        drawn.append(by_stop)
    compared = 0
    for m in range(sc.n_stops):
        n = min(len(drawn[0][m]), len(drawn[1][m]))
        assert drawn[0][m][:n] == drawn[1][m][:n]
        compared += n
    assert compared > 30


@pytest.mark.parametrize("mode", ["schedule", "headway"])
def test_dp_equals_the_oracle_with_an_od_table_and_boarding_times_per_rider(mode: str) -> None:
    """Both options of issue 12 item 4 together: each boarding's time and its rider's destination."""
    rng = np.random.default_rng(4200 + (mode == "headway"))
    checked = 0
    for model, state in _od_states(rng, 300, mode, short=True, board_time=True):
        bus = state.buses[0]
        if bus.mode == DWELL and bus.stop and state.queues[bus.stop]:
            assert_equals_oracle(model, state, 6)
            checked += 1
            if checked == 12:
                break
    assert checked == 12
