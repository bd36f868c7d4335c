"""The simulator: determinism, common random numbers, seeds, the tables it records, and its summary."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings

from safestop.errors import ConfigError, InfeasibleActionError
from safestop.model import rules
from safestop.model.builtin import builtin_scenario, load_scenario
from safestop.model.events import Alighted, Arrived, Boarded, Departed, Event, PassengersArrived
from safestop.model.plant import (
    DWELL,
    GARAGE,
    MOVE,
    BusState,
    Exogenous,
    PlantModel,
    PlantState,
    advance,
    initial_state,
)
from safestop.model.randomness import ExogenousProcess
from safestop.model.scenario import Scenario
from safestop.policies.base import Policy
from safestop.policies.baseline import TimetablePolicy
from safestop.sim.results import TABLES
from safestop.sim.simulator import BuiltinPlant, simulate
from strategies import RandomFeasiblePolicy, scenarios, seeds

RUN_FILES = {"scenario.toml", "summary.json", "trajectory.parquet", "passengers.parquet", "stops.parquet",
             "departures.parquet", "position.png", "waiting.png"}


def _files(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_the_same_seed_gives_byte_identical_files(tmp_path):
    scenario = builtin_scenario("bellaire-4bus")
    for name in ("first", "second"):
        simulate(TimetablePolicy(), BuiltinPlant(scenario),
                 seed=7, duration_s=900, record_timing=False).write(tmp_path / name)
    first, second = _files(tmp_path / "first"), _files(tmp_path / "second")
    assert RUN_FILES <= set(first)
    assert first.keys() == second.keys()
    for name in first:
        assert first[name] == second[name], f"{name} differs between two runs of one seed"


def test_with_timing_on_only_the_decision_times_differ():
    scenario = builtin_scenario("bellaire-peak")
    runs = [simulate(TimetablePolicy(), BuiltinPlant(scenario), seed=5, duration_s=600) for _ in range(2)]
    for table in TABLES:
        a, b = (r.tables[table] for r in runs)
        pd.testing.assert_frame_equal(a.drop(columns=["decision_ms"], errors="ignore"),
                                      b.drop(columns=["decision_ms"], errors="ignore"))
    ms = runs[0].tables["trajectory"]["decision_ms"]
    assert (ms > 0).all()
    summaries = [{k: v for k, v in r.summary.items() if k != "decisions"} for r in runs]
    assert json.dumps(summaries[0]) == json.dumps(summaries[1])
    assert runs[0].summary["decisions"]["count"] == 600 and runs[0].summary["decisions"]["max_ms"] > 0
    np.testing.assert_array_equal(runs[0].cost, runs[1].cost)


def test_another_seed_gives_other_outputs(tmp_path):
    scenario = builtin_scenario("bellaire-peak")
    for seed in (1, 2):
        simulate(TimetablePolicy(), BuiltinPlant(scenario), seed=seed, duration_s=900, record_timing=False).write(
            tmp_path / str(seed), figures=False)
    one, two = _files(tmp_path / "1"), _files(tmp_path / "2")
    assert one["scenario.toml"] == two["scenario.toml"]
    for name in ("passengers.parquet", "trajectory.parquet", "stops.parquet", "departures.parquet", "summary.json"):
        assert one[name] != two[name], f"{name} is the same for two seeds"


def _arrivals(result) -> pd.DataFrame:
    return result.tables["passengers"][["stop", "arrival_s"]].sort_values(["stop", "arrival_s"]).reset_index(drop=True)


@pytest.mark.parametrize("name", ["bellaire", "bellaire-peak"])
def test_two_policies_on_one_seed_see_the_same_passengers(name):
    """Common random numbers: the passenger process of a seed does not depend on the policy."""
    scenario = builtin_scenario(name)
    baseline = simulate(TimetablePolicy(), BuiltinPlant(scenario), seed=21, duration_s=1800, record_timing=False)
    other = simulate(RandomFeasiblePolicy(3), BuiltinPlant(scenario), seed=21, duration_s=1800, record_timing=False)
    assert not baseline.tables["trajectory"]["position_m"].equals(other.tables["trajectory"]["position_m"])
    pd.testing.assert_frame_equal(_arrivals(baseline), _arrivals(other))
    # the queues grow by the same batches: each batch is the seeded stream's draw for that stop and time
    exo = ExogenousProcess(scenario, 21)
    batches = _arrivals(baseline).groupby(["stop", "arrival_s"]).size()
    for m in range(scenario.n_stops):
        for t in range(0, 1801, scenario.demand.period_s):
            assert batches.get((m, t), 0) == exo.arrivals(m, t)
    # and the traffic factor of every trip (lognormal in bellaire-peak) is the same too
    factors = []
    for result in (baseline, other):
        traj = result.tables["trajectory"]
        moving = traj[traj["speed_ratio"] > 0]
        factors.append((moving["speed_mps"] / moving["speed_ratio"]).groupby([moving["bus"], moving["trip"]]).first())
    common = factors[0].index.intersection(factors[1].index)
    assert len(common) >= scenario.timetable.buses
    np.testing.assert_allclose(factors[0][common], factors[1][common], rtol=1e-12)


@pytest.mark.parametrize("seed", [-1, 1.5, "3", None, True, np.int64(-2), 2.0])
def test_seeds_that_are_not_non_negative_ints_are_rejected(bellaire, seed):
    with pytest.raises(ConfigError, match="seed must be a non-negative integer"):
        simulate(TimetablePolicy(), BuiltinPlant(bellaire), seed=seed, duration_s=10)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="seed must be a non-negative integer"):
        ExogenousProcess(bellaire, seed)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="seed must be a non-negative integer"):
        BuiltinPlant(bellaire).reset(seed=seed)  # type: ignore[arg-type]


def test_numpy_integer_seeds_are_accepted(bellaire):
    a = simulate(TimetablePolicy(), BuiltinPlant(bellaire), seed=np.int64(4), duration_s=300, record_timing=False)
    b = simulate(TimetablePolicy(), BuiltinPlant(bellaire), seed=4, duration_s=300, record_timing=False)
    pd.testing.assert_frame_equal(a.tables["passengers"], b.tables["passengers"])


@pytest.mark.parametrize("duration", [0, -5, 1.5, True, "60"])
def test_bad_durations_are_rejected(bellaire, duration):
    with pytest.raises(ConfigError, match="`duration_s` must be a positive number of seconds"):
        simulate(TimetablePolicy(), BuiltinPlant(bellaire), seed=0, duration_s=duration)  # type: ignore[arg-type]


class _Reckless(Policy):
    """Asks for the top level at once: the plant must refuse it."""

    name = "reckless"

    def decide(self, state: PlantState) -> list[int]:
        return [self.model.n_levels for _ in state.buses]


def test_the_plant_refuses_an_infeasible_level_with_a_clear_error(bellaire):
    with pytest.raises(InfeasibleActionError, match=r"bus 0 at t=0 s: level 4 is not feasible, allowed \[0\]"):
        simulate(_Reckless(), BuiltinPlant(bellaire), seed=0, duration_s=100)


def test_the_tables(bellaire):
    scenario = builtin_scenario("bellaire-4bus")
    result = simulate(TimetablePolicy(), BuiltinPlant(scenario), seed=2, duration_s=600, record_timing=False)
    traj, pax = result.tables["trajectory"], result.tables["passengers"]
    stops, deps = result.tables["stops"], result.tables["departures"]
    assert list(traj.columns) == ["t_s", "bus", "trip", "position_m", "loop_position_m", "speed_ratio", "speed_mps",
                                  "desired_position_m", "stop", "onboard", "decision_ms"]
    # one row per bus per second once it is in service (buses enter every 146 s)
    assert len(traj) == sum(600 - start for start in (0, 146, 292, 439))
    assert not traj.duplicated(["t_s", "bus"]).any()
    assert traj["stop"].dtype == "Int64" and traj["trip"].min() == 0
    np.testing.assert_allclose(traj["loop_position_m"], traj["position_m"] % 2400.0)
    assert list(pax.columns) == ["passenger_id", "stop", "arrival_s", "board_s", "bus", "alight_stop", "alight_s"]
    assert pax["passenger_id"].tolist() == list(range(len(pax)))
    assert pax["board_s"].isna().any() and pax["board_s"].notna().any()
    assert list(stops.columns) == ["t_s", "stop", "waiting"] and len(stops) == 600 * 4
    assert list(deps.columns) == ["bus", "trip", "stop", "scheduled_arrival_s", "arrival_s", "scheduled_departure_s",
                                  "departure_s", "boarded", "alighted", "left_behind"]
    first = deps.iloc[0]
    assert (first["bus"], first["trip"], first["stop"], first["departure_s"]) == (0, 0, 0, 30)
    assert deps["departure_s"].isna().sum() <= 4  # only the visits still open at the end


def test_the_summary_agrees_with_the_tables(bellaire):
    result = simulate(TimetablePolicy(), BuiltinPlant(bellaire), seed=0, duration_s=3600, record_timing=False)
    summary, pax = result.summary, result.tables["passengers"]
    totals = summary["totals"]
    stops = result.tables["stops"]
    # The run is the seconds of stops.parquet; the batch at t = 3600 (end of the last second) is after it.
    assert int(stops["t_s"].max()) == 3599 and int(pax["arrival_s"].max()) == 3600
    within = pax[pax["arrival_s"] < 3600]
    assert totals["arrived"] == len(within) == totals["boarded"] + totals["waiting_at_end"]
    assert totals["boarded"] == int(pax["board_s"].notna().sum())
    assert totals["never_picked_up"] == totals["waiting_at_end"] == int(within["board_s"].isna().sum())
    # ... and the riders never picked up are the last row of stops.parquet less who boarded in that last second.
    last = int(stops.loc[stops["t_s"] == 3599, "waiting"].sum())
    assert totals["waiting_at_end"] == last - int((pax["board_s"] == 3600).sum())
    assert totals["passenger_seconds"] == float(stops["waiting"].sum())
    waits = (within["board_s"].fillna(3600).astype("int64") - within["arrival_s"]).to_numpy(float)
    assert totals["mean_wait_incl_unserved_s"] == pytest.approx(waits.mean())
    assert totals["cost_J"] == pytest.approx(float(result.cost.sum()))
    assert totals["left_behind_departures"] == int(result.tables["departures"]["left_behind"].sum())
    assert totals["left_behind"] <= totals["left_behind_departures"]
    (bus,) = summary["buses"]
    assert bus["departures_before_schedule"] == 0
    assert bus["departure_deviation_s"]["max"] == 0  # the baseline keeps bellaire's timetable to the second
    traj = result.tables["trajectory"]
    assert bus["moving_s"] == int((traj["speed_ratio"] > 0).sum())
    assert summary["decisions"]["count"] == 3600 and summary["decisions"]["max_ms"] == 0.0
    for stop in summary["stops"]:
        mine = pax[(pax["stop"] == stop["stop"]) & pax["board_s"].notna()]
        waits = (mine["board_s"].astype("int64") - mine["arrival_s"]).to_numpy()
        assert stop["wait_s"]["max"] == waits.max() and stop["wait_s"]["mean"] == pytest.approx(waits.mean())



def test_the_summary_agrees_with_the_tables_over_a_measurement_window(make_scenario):
    # A virtual-bus start and a window [600, 3000) of a 3600 s run: the riders measured are those who
    # arrive in the window, followed to the end of the run; passenger-seconds are the window's rows.
    scenario = make_scenario(startup={"arrivals": "after_virtual_bus", "warmup_s": 600, "measure_until_s": 3000},
                             boarding={"capacity": 12})
    result = simulate(TimetablePolicy(), BuiltinPlant(scenario), seed=3, duration_s=3600, record_timing=False)
    totals, pax, stops = result.summary["totals"], result.tables["passengers"], result.tables["stops"]
    deps = result.tables["departures"]
    within = pax[(pax["arrival_s"] >= 600) & (pax["arrival_s"] < 3000)]
    assert totals["arrived"] == len(within) == totals["boarded"] + totals["never_picked_up"]
    assert totals["never_picked_up"] == totals["waiting_at_end"] == int(within["board_s"].isna().sum()) > 0
    window = stops[(stops["t_s"] >= 600) & (stops["t_s"] < 3000)]
    assert totals["passenger_seconds"] == float(window["waiting"].sum())
    waits = (within["board_s"].fillna(3600).astype("int64") - within["arrival_s"]).to_numpy(float)
    assert totals["mean_wait_incl_unserved_s"] == pytest.approx(waits.mean())
    assert result.summary["service"]["route"]["never_picked_up"] == totals["never_picked_up"]
    assert result.summary["service"]["route"]["mean_wait_incl_unserved_s"] == pytest.approx(waits.mean())
    # left behind once per measured rider, by any bus; the per-departure count over the measured trips
    assert 0 < totals["left_behind"] <= len(within)
    start = {n: int(d) for n, d in enumerate(PlantModel(scenario).timetable.departure_s[:, 0])}
    measured = deps[deps["trip"].map(lambda n: 600 <= start.get(int(n), -1) < 3000 if pd.notna(n) else False)]
    assert totals["left_behind_departures"] == int(measured["left_behind"].sum())
    for row in result.summary["stops"]:
        assert row["arrived"] == row["boarded"] + row["never_picked_up"]

def test_the_run_folder_holds_the_scenario_that_ran(tmp_path, make_scenario):
    scenario = make_scenario(boarding={"capacity": 40}, demand={"profile": [[0, 1.0], [300, 2.0]]})
    simulate(TimetablePolicy(), BuiltinPlant(scenario),
             seed=1, duration_s=120, record_timing=False).write(tmp_path / "run",
                                                                                           figures=False)
    assert load_scenario(str(tmp_path / "run" / "scenario.toml")) == scenario
    assert Scenario.from_toml((tmp_path / "run" / "scenario.toml").read_text()) == scenario
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["seed"] == 1 and summary["duration_s"] == 120 and summary["policy"]["name"] == "baseline"


# --- the plant against the rules ------------------------------------------------------------------
#
# Each rule of SPEC.md is written once, in safestop.model.rules. What follows asks the rules module itself,
# second by second, what a bus may do and what its doors and wheels do in the second, and checks that
# the plant did exactly that (its wiring: which schedule, which stop, which mode, in which order).
# The dynamic program is checked against the brute-force oracle on the plant in test_controller.


def _rules_feasible(model: PlantModel, state: PlantState, bus: BusState) -> tuple[int, ...]:
    """The levels the rules allow ``bus``, from safestop.model.rules and the timetable alone."""
    if bus.mode == MOVE:
        zone = rules.zone_start_m(bus.ordinal, bus.stop, model.theta[bus.stop], model.loop_m, model.delta)
        return rules.moving_levels(bus.level, model.n_levels, zone - bus.position_m, model.lam * bus.traffic_mps)
    if bus.mode == DWELL:
        sched = model.timetable.scheduled(bus.index, bus.ordinal, bus.stop)
        if sched is None:
            return (0,)
        done = rules.doors_done(bus.to_alight, state.queues[bus.stop], bus.onboard, model.capacity)
        return rules.OPTIONS[rules.departure_option(
            state.t_s, bus.arrival_s, sched[0], sched[1], bus.to_alight, done,
            model.scenario.operations.mode == "schedule" or bus.stop == 0,
            model.scenario.operations.extra_dwell_s, model.scenario.operations.max_hold_s,
            model.scenario.operations.max_late_dwell_s, model.scenario.operations.late_from)]
    return (0,)


def _rules_cost(model: PlantModel, state: PlantState, levels: list[int]) -> float:
    """The paper's J from the rules' speed term and the timetable's pd."""
    cost = model.a1 * sum(state.queues)
    for bus, level in zip(state.buses, levels, strict=True):
        if bus.mode == GARAGE:
            continue
        cost += model.a2 * (model.timetable.desired_position(bus.index, state.t_s) - bus.position_m)
        if not (bus.mode == DWELL and bus.stop == 0):
            cost += model.a3 * rules.speed_cost(level, model.lam, model.ud_min, model.ud_max)
    return cost


def _check_second(model: PlantModel, before: PlantState, levels: list[int], after: PlantState,
                  events: list[Event], exo: Exogenous) -> None:
    """What the plant did in one second is what the rules say, bus by bus and stop by stop."""
    boarded = {(ev.bus, ev.stop): ev.n for ev in events if isinstance(ev, Boarded)}
    bound_for = {(ev.bus, ev.stop): ev.destinations for ev in events if isinstance(ev, Boarded)}
    alighted = {(ev.bus, ev.stop): ev.n for ev in events if isinstance(ev, Alighted)}
    departed = {ev.bus: ev for ev in events if isinstance(ev, Departed)}
    arrived = {ev.bus: ev for ev in events if isinstance(ev, Arrived)}
    batches = {ev.stop: ev.n for ev in events if isinstance(ev, PassengersArrived)}
    # queues: what arrived minus what boarded
    for m in range(model.n_stops):
        took = sum(n for (_, stop), n in boarded.items() if stop == m)
        assert after.queues[m] == before.queues[m] - took + batches.get(m, 0), f"queue of stop {m}"
    dwellers_at: dict[int, int] = {}
    for bus, level in zip(before.buses, levels, strict=True):
        if (bus.mode == DWELL and level == 0) or (bus.mode == MOVE and level == 0):
            dwellers_at[bus.stop] = dwellers_at.get(bus.stop, 0) + 1
    for bus, level, new in zip(before.buses, levels, after.buses, strict=True):
        h = bus.index
        if bus.mode == MOVE and level > 0:
            assert new.mode == MOVE and new.level == level
            assert new.position_m == bus.position_m + rules.move_m(level, model.lam, bus.traffic_mps)
        elif bus.mode == DWELL and level == 1:
            assert departed[h] == Departed(h, bus.stop, before.t_s, after.queues[bus.stop] - batches.get(bus.stop, 0))
            assert new.mode == MOVE and new.stop == (bus.stop + 1) % model.n_stops and new.to_alight == 0
            # onto the segment from this stop: with segment speeds its own c_s times the relative factor
            speeds = model.scenario.route.segment_speeds_mps
            c = bus.traffic_mps if speeds is None else rules.segment_mps(
                speeds[bus.stop], bus.traffic_draw_mps, model.scenario.traffic.factor_mps)
            assert new.traffic_mps == c
            assert new.position_m == bus.position_m + rules.move_m(1, model.lam, c)
            if model.od:  # riders not let off alight at the next stop
                assert new.onboard_to == rules.od_depart(bus.onboard_to, bus.to_alight, new.stop)
        elif bus.mode == MOVE and level == 0:
            assert new.mode == DWELL and new.arrival_s == before.t_s and arrived[h].stop == bus.stop
            if bus.stop == 0:
                # the depot empties the bus on arrival; the next trip may board in the same second
                assert alighted.get((h, 0), 0) == bus.onboard and new.to_alight == 0
                assert new.onboard == boarded.get((h, 0), 0) and new.ordinal == bus.ordinal + 1
            elif model.od:  # exactly the riders bound for the stop, no draw
                riders, to_alight, onboard_to = rules.od_arrival(bus.stop, bus.onboard, bus.onboard_to)
                off, _ = rules.alight_step(to_alight, 0.0, model.alight_rate)
                assert alighted.get((h, bus.stop), 0) == off
                assert new.to_alight == to_alight - off
                assert new.onboard_to == rules.od_board(onboard_to, bound_for.get((h, bus.stop), ()))
            else:
                draw = exo.alighting(h, bus.visits)
                riders, to_alight = rules.riders_at_arrival(bus.stop, bus.onboard, draw)
                off, _ = rules.alight_step(to_alight, 0.0, model.alight_rate)
                assert alighted.get((h, bus.stop), 0) == off
                assert new.to_alight == to_alight - off
        elif bus.mode == DWELL and level == 0 and dwellers_at[bus.stop] == 1:
            # a bus alone at its stop: one second of the rules' doors
            off, credit = rules.alight_step(bus.to_alight, bus.alight_credit, model.alight_rate)
            assert alighted.get((h, bus.stop), 0) == off and new.alight_credit == credit
            can_board = model.timetable.scheduled(h, bus.ordinal, bus.stop) is not None
            space = model.capacity - (bus.onboard - off)
            if model.board_time is None:
                on, credit = rules.board_step(before.queues[bus.stop], space, bus.board_credit, model.board_rate,
                                              can_board)
                assert new.board_credit == credit and new.board_elapsed_s == 0
            else:  # boarding times per rider: the door's elapsed seconds and the bus's n-th boarding's draw
                worked = rules.board_time_step(before.queues[bus.stop], space, bus.board_elapsed_s, can_board)
                n = bus.boardings if worked == 1 else bus.boardings - 1
                done = bool(worked) and exo.boarding_done(h, n, worked, model.board_time)
                on, elapsed = rules.board_time_end(worked, done)
                assert new.boardings == bus.boardings + (worked == 1)
                assert new.board_elapsed_s == elapsed and new.board_credit == 0.0
            assert boarded.get((h, bus.stop), 0) == on
            assert new.onboard == bus.onboard - off + on and new.to_alight == bus.to_alight - off
            if model.od:  # the boarders join the riders bound for their destinations
                assert new.onboard_to == rules.od_board(bus.onboard_to, bound_for.get((h, bus.stop), ()))
                assert len(bound_for.get((h, bus.stop), ())) == on
        if bus.mode != GARAGE:
            assert new.onboard == bus.onboard - alighted.get((h, bus.stop), 0) + boarded.get((h, bus.stop), 0)


def _variant(name: str, **sections: dict) -> Scenario:
    data = builtin_scenario(name).model_dump()
    for section, values in sections.items():
        data[section] = {**data[section], **values}
    return Scenario.from_dict(data)


REFERENCE_CASES = {
    "bellaire": (lambda: builtin_scenario("bellaire"), 0),
    "bellaire-4bus": (lambda: builtin_scenario("bellaire-4bus"), 1),
    "bellaire-peak": (lambda: builtin_scenario("bellaire-peak"), 2),
    "small-fast-doors": (lambda: _variant("bellaire-4bus", boarding={"capacity": 8, "board_rate_pps": 2.5,
                                                                      "alight_rate_pps": 0.3}), 3),
    "headway-mode": (lambda: _variant("bellaire-peak", operations={"mode": "headway", "max_hold_s": 30}), 4),
    "od-small-doors": (lambda: _variant("bellaire-od", boarding={"capacity": 8, "board_rate_pps": 2.5,
                                                                 "alight_rate_pps": 0.3}), 5),
}


def _lockstep(scenario: Scenario, policy: Policy, seed: int, duration_s: int) -> None:
    """Run the plant second by second; every query, cost, event and state change must be the rules'."""
    model = PlantModel(scenario)
    exo = ExogenousProcess(scenario, seed)  # indexed draws: the check can ask for the same draw again
    state = initial_state(model, exo)
    policy.reset(model)
    for _ in range(duration_s):
        for bus in state.buses:
            assert model.feasible_levels(state, bus) == _rules_feasible(model, state, bus)
        levels = policy.decide(state)
        before = state.copy()
        events: list[Event] = []
        cost = advance(model, state, levels, exo, events)
        assert cost == _rules_cost(model, before, levels)
        _check_second(model, before, levels, state, events, exo)


@pytest.mark.parametrize("case", sorted(REFERENCE_CASES))
def test_the_plant_applies_the_rules_second_by_second(case):
    build, seed = REFERENCE_CASES[case]
    scenario = build()
    _lockstep(scenario, TimetablePolicy(), seed, 1500)
    _lockstep(scenario, RandomFeasiblePolicy(seed + 100), seed, 1500)


@settings(max_examples=15, deadline=None)
@given(scenario=scenarios(), seed=seeds, policy_seed=seeds)
def test_the_plant_applies_the_rules_on_random_scenarios(scenario, seed, policy_seed):
    _lockstep(scenario, RandomFeasiblePolicy(policy_seed), seed, 300)


@pytest.mark.parametrize("case", ["bellaire-4bus", "headway-mode"])
def test_the_recorded_trajectory_and_queues_are_the_states_second_by_second(case):
    """The recorder's tables against a plain recording of the plant's states."""
    build, seed = REFERENCE_CASES[case]
    scenario = build()
    duration = 1200
    result = simulate(RandomFeasiblePolicy(seed), BuiltinPlant(scenario),
                      seed=seed, duration_s=duration, record_timing=False)
    plant = BuiltinPlant(scenario)
    model, (state, _), policy = plant.model, plant.reset(seed=seed), RandomFeasiblePolicy(seed)
    policy.reset(model)
    rows, waiting = [], []
    for t in range(duration):
        levels = policy.decide(state)
        waiting += [(t, m, q) for m, q in enumerate(state.queues)]
        for bus, level in zip(state.buses, levels, strict=True):
            if bus.mode == GARAGE:
                continue
            trip = model.timetable.trip_of(bus.index, bus.ordinal)
            u = level * model.lam
            rows.append((t, bus.index, -1 if trip is None else trip, bus.position_m, bus.position_m % model.loop_m,
                         u, u * bus.traffic_mps, model.timetable.desired_position(bus.index, t),
                         bus.stop if bus.mode == DWELL else -1, bus.onboard, 0.0))
        state, _, _ = plant.step(levels)
    traj = result.tables["trajectory"]
    expected = pd.DataFrame(rows, columns=list(traj.columns)).sort_values(["t_s", "bus"], kind="stable")
    expected = expected.reset_index(drop=True)
    expected["stop"] = pd.Series(expected["stop"], dtype="Int64").mask(expected["stop"] < 0)
    pd.testing.assert_frame_equal(traj, expected, check_exact=True, check_dtype=False)
    assert (traj.dtypes.astype(str).tolist() == ["int64", "int64", "int64", "float64", "float64", "float64", "float64",
                                                 "float64", "Int64", "int64", "float64"])
    pd.testing.assert_frame_equal(result.tables["stops"], pd.DataFrame(waiting, columns=["t_s", "stop", "waiting"]),
                                  check_exact=True)
